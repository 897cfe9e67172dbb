"""``annfw train``: data sets, the Table 2 identification grid, the shipped identifier,
the ANN controllers and the gantry identification.  See docs/training.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from annfw.errors import InputError
from annfw.files import check_output_dir, check_output_file

REPO = Path(__file__).resolve().parent.parent
MODELS = REPO / "models"
REPORT_DIR = REPO / "docs" / "training"


def register(sub) -> None:
    p = sub.add_parser("train", help="train identifiers and controllers (docs/training.md)",
                       description="Generate data sets, train and evaluate annfw's networks.")
    tsub = p.add_subparsers(dest="train_command", metavar="WHAT")

    d = tsub.add_parser("data", help="generate the Table 1 records of 001 on the simulated rack")
    d.add_argument("--out", type=Path, default=MODELS / "data", help="directory for eps_*.csv")
    d.add_argument("--seed", type=int, default=None, help="random seed (default: annfw.models.datasets.SEED)")
    d.add_argument("--rack", choices=("shipped", "lag-variant", "rate-variant"), default="shipped",
                   help="the rack and PID loop the records come from: the shipped rack (default), or a "
                        "variant of models/calibrate.py that also meets the 0.5 Hz lag (docs/plants.md): "
                        "lag-variant (PID limited to +-1.05 V, holds only about +-11 deg) or rate-variant "
                        "(reference rate-limited to 39.7 deg/s)")
    d.set_defaults(func=cmd_data)

    i = tsub.add_parser("identifier", help="Table 2 grid (paper's BP) + baselines + best identifier")
    i.add_argument("--data", type=Path, default=MODELS / "data",
                   help="directory with eps_{train,validation,sine,square,triangle}.csv "
                        "(generated if absent and the directory is the default)")
    i.add_argument("--out-dir", type=Path, default=REPORT_DIR, help="where the CSV and PNG go")
    i.add_argument("--bp-mode", choices=("online", "batch"), default="online",
                   help="online: update per sample as Algorithm 1 (default); batch: per iteration")
    i.add_argument("--seed", type=int, default=1, help="seed of the grid's initial weights")
    i.add_argument("--model", type=Path, default=MODELS / "eps_identifier_sim.json",
                   help="where the best identifier is written")
    i.add_argument("--starts", type=int, default=4, help="random starts of the best identifier")
    i.add_argument("--hidden", type=int, default=5, help="hidden neurons of the best identifier (paper: 5)")
    i.add_argument("--bias", action="store_true", help="give the best identifier biases (paper: none)")
    i.add_argument("--regressors", default="r0,r1,r2,y1,y2",
                   help="inputs of the best identifier, signal and lag (default: the paper's r0,r1,r2,y1,y2); "
                        "e.g. r0,r1,y1,y2,y3")
    i.add_argument("--no-grid", action="store_true", help="skip the grid")
    i.add_argument("--no-best", action="store_true", help="skip the best identifier")
    i.add_argument("--quiet", action="store_true", help="no progress bars")
    i.set_defaults(func=cmd_identifier)

    c = tsub.add_parser("controller", help="6-10-1 controller: PID imitation (000) and closed-loop refmodel")
    c.add_argument("--method", choices=("imitation", "refmodel", "both"), default="both")
    c.add_argument("--out-dir", type=Path, default=MODELS, help="where the model files go")
    c.add_argument("--report-dir", type=Path, default=REPORT_DIR, help="where figures go")
    c.add_argument("--linear-iter", type=int, default=60,
                   help="LM iterations of refmodel stage 1: the 6 coefficients of a linear controller "
                        "(started from the PID), embedded in the network; 0 starts from the imitation")
    c.add_argument("--refmodel-iter", type=int, default=15,
                   help="LM iterations of refmodel stage 2: all 70 weights, nominal plant")
    c.add_argument("--wn", type=float, default=55.0, help="reference model natural frequency (rad/s)")
    c.add_argument("--current-limit", default="none", metavar="none|board|AMPS",
                   help="train the refmodel for the firmware's current-limit foldback: 'board' "
                        "(models/eps_rack.toml's current_limit_a), a limit in A, or 'none' (default); the "
                        "network goes to eps_controller_6-10-1_refmodel_<A>A.json (start it with --init)")
    c.add_argument("--foldback-iter", type=int, default=FOLDBACK_ITER,
                   help="with --current-limit: LM iterations after stage 2 behind the foldback itself "
                        "(stage 2 is on the penalty alone: through the foldback LM stalls)")
    c.add_argument("--current-weight", default=CURRENT_WEIGHTS,
                   help="with --current-limit: weights of the penalty on current above the limit "
                        "(deg^2/A^2 per period), one stage 2 of --refmodel-iter per weight, comma-separated "
                        f"(default {CURRENT_WEIGHTS})")
    c.add_argument("--robust-iter", type=int, default=0,
                   help="LM iterations of a second refmodel stage whose objective adds perturbed plants "
                        "(extra delay, inertia +20%%, friction -20%%); default 0 (it costs nominal settling)")
    c.add_argument("--init", type=Path, default=None,
                   help="start the refmodel training from this controller model file (default: the imitation)")
    c.add_argument("--no-eval", action="store_true", help="skip the closed-loop evaluation")
    c.add_argument("--quiet", action="store_true", help="no progress bars")
    c.set_defaults(func=cmd_controller)

    g = tsub.add_parser("gantry", help="NARX/NOE (LM) and least-squares identification of the gantry (002)")
    g.add_argument("--report-dir", type=Path, default=REPORT_DIR)
    g.add_argument("--alpha", type=float, default=1e-4, help="LM regularisation (weight decay)")
    g.add_argument("--quiet", action="store_true")
    g.set_defaults(func=cmd_gantry)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def _load_records(data: Path, generate_if_missing: bool, quiet: bool):
    from annfw.models import datasets as ds

    files = [data / f"eps_{n}.csv" for n in ds.TABLE1]
    if not all(f.exists() for f in files):
        if not generate_if_missing:
            missing = [str(f) for f in files if not f.exists()]
            raise InputError(missing[0], None, "record not found (expected eps_<name>.csv for "
                             f"{', '.join(ds.TABLE1)}; 'annfw train data --out DIR' writes them)")
        if not quiet:
            print(f"generating the Table 1 records into {data}", file=sys.stderr)
        ds.write_all(ds.generate(), data)
    return ds.read_all(data)


def cmd_data(args) -> int:
    from annfw.models import datasets as ds

    check_output_dir(args.out, "--out")   # before any work: not a file, not under a file, writable
    recs = ds.generate(ds.rack_loop(args.rack), seed=ds.SEED if args.seed is None else args.seed)
    if args.rack != "shipped":
        for rec in recs.values():
            rec.meta["source"] = f"annfw simulated EPS rack, models/calibrate.py {args.rack}, PID loop"
    for p in ds.write_all(recs, args.out):
        print(p)
    return 0


def _rel(p: Path) -> str:
    """``p`` relative to the repository when inside it (reports must not name this checkout)."""
    try:
        return Path(p).resolve().relative_to(REPO).as_posix()
    except ValueError:
        return str(p)


def _fmt(x: float) -> str:
    return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.2f}"


def cmd_identifier(args) -> int:
    from annfw.models import datasets as ds
    from annfw.models.training import grid as gr
    from annfw.models.training import reports
    from annfw.models.training.identifier import parse_regressors, train_identifier
    from annfw.models.training.progress import Progress

    try:
        regressors = parse_regressors(args.regressors)
    except ValueError as exc:
        raise InputError(None, "--regressors", str(exc)) from None
    check_output_dir(args.out_dir, "--out-dir")   # before any work: not a file, not under a file, writable
    if not args.no_best:
        check_output_file(args.model, "--model")
    recs = _load_records(args.data, args.data == MODELS / "data", args.quiet)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    summary: dict = {}
    base = reports.baselines(recs)
    summary["baselines"] = {k: {"params": v["params"], **{t: v[t] for t in ds.TEST_RECORDS}}
                            for k, v in base.items()}
    best_fits = None
    if not args.no_best:
        t0 = time.monotonic()
        with Progress(args.starts, "identifier LM+NOE", enabled=not args.quiet) as p:
            res = train_identifier(recs, starts=args.starts, hidden=args.hidden, bias=args.bias,
                                   regressors=regressors, progress=p)
        res.model.save(args.model)
        best_fits = res.fits
        reports.plot_identifier(args.out_dir / "identifier_free_run.png", res.model, recs, base["TFE"]["_model"])
        summary["best"] = {"model": _rel(args.model), "regressors": args.regressors, "hidden": args.hidden,
                           "bias": args.bias, "starts": args.starts, "fits": res.fits,
                           "seconds": time.monotonic() - t0}
    if not args.no_grid:
        rng = ds.scaling_ranges(recs["train"])
        train = ds.scaled(recs["train"], rng)
        tests = {n: ds.scaled(recs[n], rng) for n in ds.TEST_RECORDS}
        t0 = time.monotonic()
        with Progress(max(gr.ITERATIONS), f"Table 2 grid ({args.bp_mode} BP)", enabled=not args.quiet) as p:
            rows, _ = gr.run_grid(train, tests, mode=args.bp_mode, seed=args.seed, progress=p)
        el = time.monotonic() - t0
        csv_path = args.out_dir / f"identifier_grid_{args.bp_mode}.csv"
        png_path = args.out_dir / f"identifier_grid_{args.bp_mode}.png"
        reports.write_grid_csv(csv_path, rows, base, best_fits)
        reports.plot_grid(png_path, rows, base, best_fits)
        bg = reports.best_of_grid(rows)
        summary["grid"] = {"csv": _rel(csv_path), "png": _rel(png_path), "seconds": el, "mode": args.bp_mode,
                           "best": {t: {k: {"fit": v[0], "row": v[1].no, "lr": v[1].lr}
                                        for k, v in bg[t].items()} for t in bg}}
        print(f"grid ({args.bp_mode} BP, {el:.1f} s): {csv_path}, {png_path}")
        for t in ds.TEST_RECORDS:
            fr, osa = bg[t]["free_run"], bg[t]["one_step"]
            print(f"  best {t:8s} free run {fr[0]:7.2f} % (row {fr[1].no}, lr {fr[1].lr:g})   "
                  f"one step {osa[0]:7.2f} % (row {osa[1].no}, lr {osa[1].lr:g})")
    for k in ("TFE", "ARX"):
        print(f"  {k} free run: " + ", ".join(f"{t} {_fmt(base[k][t]['free_run'])} %" for t in ds.TEST_RECORDS))
    if best_fits:
        print(f"best identifier -> {args.model}")
        for t, f in best_fits.items():
            print(f"  {t:10s} free run {f['free_run']:7.3f} %   one step {f['one_step']:7.3f} %")
    name = "identifier_summary.json" if not args.no_best else f"identifier_grid_{args.bp_mode}.json"
    from annfw.models.training.model_io import _finite

    (args.out_dir / name).write_text(json.dumps(_finite(summary), indent=2, default=float) + "\n")
    return 0


CURRENT_WEIGHTS = "0.01"        # deg^2 per A^2 of current above the limit, per period; one stage each
FOLDBACK_ITER = 4         # LM iterations behind the foldback after the penalty stage


def _current_limit(text: str):
    from annfw.models.training.loop import CurrentLimit, board_current_limit

    if text == "none":
        return None
    if text == "board":
        lim = board_current_limit()
        if lim is None:
            raise InputError(None, "--current-limit", "the board file has no current_limit_a")
        return lim
    try:
        a = float(text)
    except ValueError:
        a = math.nan
    if not (math.isfinite(a) and a > 0):
        raise InputError(None, "--current-limit", f"expected none, board or a limit in A, got {text!r}")
    base = board_current_limit() or CurrentLimit(a)
    return CurrentLimit(a, base.v_per_a_step, base.u_max)


def controller_files(out_dir: Path) -> dict[str, Path]:
    """The controller files of ``out_dir`` the report covers, by report name."""
    files = {"ANN imitation": out_dir / "eps_controller_6-10-1.json",
             "ANN refmodel": out_dir / "eps_controller_6-10-1_refmodel.json"}
    for f in sorted(out_dir.glob("eps_controller_6-10-1_refmodel_*A.json")):
        files[f"ANN refmodel {f.stem.rsplit('_', 1)[1][:-1]} A"] = f
    return files


def cmd_controller(args) -> int:
    from annfw.models.training import controller as ct
    from annfw.models.training.controller_report import evaluate_all
    from annfw.models.training.loop import AnnController
    from annfw.models.training.model_io import load_narx
    from annfw.models.training.progress import Progress

    check_output_dir(args.out_dir, "--out-dir")   # before any work: not a file, not under a file, writable
    if not args.no_eval:
        check_output_dir(args.report_dir, "--report-dir")
    if args.init is not None:
        load_narx(args.init)   # a missing or bad --init: exit 2 before the training
    args.out_dir.mkdir(parents=True, exist_ok=True)
    limit = _current_limit(args.current_limit)
    wn = args.wn
    try:
        cws = [0.0] if limit is None else [float(x) for x in str(args.current_weight).split(",")]
    except ValueError:
        raise InputError(None, "--current-weight", f"expected comma-separated numbers, got {args.current_weight!r}")
    if not cws or any(not (math.isfinite(x) and x >= 0) for x in cws):
        raise InputError(None, "--current-weight", f"expected weights >= 0, got {args.current_weight!r}")
    cw = cws[-1]
    lim_kw = {"current_limit": limit, "current_weight": cws[0], "foldback": limit is None}
    t0 = time.monotonic()
    imi = ct.train_imitation()
    print(f"imitation: LM {imi.info['lm_iterations']} it ({imi.info['lm_stop']}), "
          f"{time.monotonic() - t0:.2f} s, test MSE {imi.info['mse_V2']['test']:.3g} V^2")
    models = {}
    if args.method in ("imitation", "both"):
        path = args.out_dir / "eps_controller_6-10-1.json"
        imi.model.save(path)
        models["ANN imitation"] = (imi.model, path)
    if args.method in ("refmodel", "both"):
        start = imi.model.net
        stages = {}
        if args.init is not None:
            from annfw.models.training.model_io import load_narx

            start_model = load_narx(args.init)
            if start_model.regressors != ct.REGRESSORS or start_model.net.n_hidden != ct.HIDDEN:
                raise InputError(str(args.init), "inputs", "expected a 6-10-1 controller with the inputs of 000 eq. (14)")
            start = start_model.net
        elif args.linear_iter > 0:
            t0 = time.monotonic()
            with Progress(args.linear_iter, "refmodel LM, linear stage", enabled=not args.quiet) as p:
                start, stages["linear_stage"] = ct.train_linear_start(
                    wn=wn, max_iter=args.linear_iter, progress=p, **lim_kw)
            li = stages["linear_stage"]
            print(f"refmodel stage 1 (linear controller, 6 coefficients): LM {li['lm_iterations']} it "
                  f"({li['lm_stop']}), {time.monotonic() - t0:.1f} s, cost {li['cost_start']:.4g} -> {li['cost_end']:.4g}")
        ref = None
        for j, w in enumerate(cws):
            t0 = time.monotonic()
            with Progress(args.refmodel_iter, "refmodel LM", enabled=not args.quiet) as p:
                ref = ct.train_refmodel(start if ref is None else ref.model, wn=wn, max_iter=args.refmodel_iter,
                                        progress=p, **dict(lim_kw, current_weight=w))
            stages["nominal_stage" if j == 0 else f"nominal_stage_{j + 1}"] = ref.info
            what = "" if limit is None else f", penalty {w:g} deg^2/A^2 on current above {limit.limit_a:g} A"
            print(f"refmodel stage 2 (all weights, nominal plant{what}): LM {ref.info['lm_iterations']} it "
                  f"({ref.info['lm_stop']}), {time.monotonic() - t0:.1f} s, "
                  f"cost {ref.info['cost_start']:.4g} -> {ref.info['cost_end']:.4g}")
        if limit is not None and args.foldback_iter > 0:
            t0 = time.monotonic()
            with Progress(args.foldback_iter, "refmodel LM, behind the foldback", enabled=not args.quiet) as p:
                ref = ct.train_refmodel(ref.model, wn=wn, max_iter=args.foldback_iter, progress=p,
                                        current_limit=limit, current_weight=cw, foldback=True)
            stages["foldback_stage"] = ref.info
            print(f"refmodel stage 2b (behind the {limit.limit_a:g} A foldback, same penalty): LM "
                  f"{ref.info['lm_iterations']} it ({ref.info['lm_stop']}), {time.monotonic() - t0:.1f} s, "
                  f"cost {ref.info['cost_start']:.4g} -> {ref.info['cost_end']:.4g}")
        if args.robust_iter > 0:
            t0 = time.monotonic()
            with Progress(args.robust_iter, "refmodel LM, robust", enabled=not args.quiet) as p:
                ref = ct.train_refmodel(ref.model, wn=wn, max_iter=args.robust_iter,
                                        variants=ct.ROBUST_VARIANTS, progress=p,
                                        **dict(lim_kw, current_weight=cw))
            print(f"refmodel stage 3 (nominal + 3 perturbed plants): LM {ref.info['lm_iterations']} it "
                  f"({ref.info['lm_stop']}), {time.monotonic() - t0:.1f} s, "
                  f"cost {ref.info['cost_start']:.4g} -> {ref.info['cost_end']:.4g}")
        ref.model.metadata.update(stages)
        ref.model.metadata["training"] = (
            "annfw train controller --method refmodel: LM through the simulated rack on a closed-loop "
            "reference-model objective; stage 1 a linear controller started from the PID and embedded in "
            "the network, stage 2 all weights on the nominal plant, stage 3 with perturbed plants")
        path, name = args.out_dir / "eps_controller_6-10-1_refmodel.json", "ANN refmodel"
        if limit is not None:
            path, name = args.out_dir / f"eps_controller_6-10-1_refmodel_{limit.limit_a:g}A.json", \
                f"ANN refmodel {limit.limit_a:g} A"
            ref.model.name = f"eps_controller_refmodel_{limit.limit_a:g}A"
            ref.model.description = (
                f"6-10-1 tanh ANN controller (structure of 000 eq. (13)-(14), no biases) trained by annfw with "
                f"Levenberg-Marquardt on a closed-loop reference-model objective through the simulated rack, "
                f"behind the firmware's current-limit foldback ({limit.limit_a:g} A, {limit.v_per_a_step:g} V "
                f"per A of excess per step): a penalty on current above the limit, then behind the foldback.")
            ref.model.metadata["training"] = (
                f"annfw train controller --method refmodel --current-limit {args.current_limit}: "
                + ref.model.metadata["training"][len("annfw train controller --method refmodel: "):]
                + f"; {limit.limit_a:g} A: stage 2 with the penalty weights {','.join(f'{x:g}' for x in cws)} "
                  f"deg^2/A^2, stage 2b behind the firmware's foldback, wn {wn:g} rad/s"
                  + ("" if args.init is None else f", started from {Path(args.init).name}"))
        ref.model.save(path)
        models[name] = (ref.model, path)
    for name, (_, path) in models.items():
        print(f"{name} -> {path}")
    # the report covers every shipped controller: those not trained in this run from their files
    for name, path in controller_files(args.out_dir).items():
        if name not in models and path.exists():
            models[name] = (load_narx(path), path)
    models = {k: models[k] for k in sorted(models, key=lambda k: (k != "ANN imitation", k))}
    if not args.no_eval:
        out = evaluate_all({k: AnnController(m) for k, (m, _) in models.items()}, args.report_dir,
                           progress=not args.quiet)
        for name, (m, path) in models.items():     # the nominal figures travel with the model
            m.metadata["figures"] = out[name]["nominal"]["scenarios"]
            m.metadata["pid_figures"] = out["PID"]["nominal"]["scenarios"]
            lim_case = next((k for k in out[name] if k.startswith("nominal, ")), None)
            if lim_case is not None:
                m.metadata["figures_current_limit"] = {"case": lim_case, "scenarios": out[name][lim_case]["scenarios"]}
            m.save(path)
    return 0


def cmd_gantry(args) -> int:
    from annfw.models.training.gantry_id import run as run_gantry

    check_output_dir(args.report_dir, "--report-dir")   # before any work
    run_gantry(args.report_dir, alpha=args.alpha, progress=not args.quiet)
    return 0
