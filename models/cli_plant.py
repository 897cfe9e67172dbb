"""``annfw plant``: the plant models on the command line.

* ``annfw plant linearize gantry [--json]``: A, B, C, D of the gantry crane
  about rest (002 eq. (3)-(4)).
"""

from __future__ import annotations

import json

from annfw.errors import InputError

PLANTS = ("gantry",)


def cmd_linearize(args) -> int:
    from annfw.models import gantry

    if args.plant not in PLANTS:
        raise InputError(None, "PLANT", f"expected one of {', '.join(PLANTS)}, got {args.plant!r}")
    a, b, c, d = gantry.linearize()
    doc = {"A": a.tolist(), "B": b.tolist(), "C": c.tolist(), "D": d.tolist(), "states": list(gantry.STATES)}
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"gantry crane (002 eq. (3)-(4)), states {', '.join(gantry.STATES)}, input U_m [V]")
    for name in ("A", "B", "C", "D"):
        print(f"{name} =")
        for row in doc[name]:
            print("  [" + "  ".join(f"{x:11.5g}" for x in row) + "]")
    return 0


def register(sub) -> None:
    p = sub.add_parser("plant", help="plant models: linearisation (docs/plants.md)",
                       description="Plant models of the source papers.")
    psub = p.add_subparsers(dest="plant_command", metavar="ACTION")
    lin = psub.add_parser("linearize", help="A, B, C, D about rest",
                          description="Linearise a plant about its rest position.  gantry: the crane of "
                                      "002 eq. (3)-(4), states x_c, alpha, x_c_dot, alpha_dot, input U_m [V].")
    lin.add_argument("plant", metavar="PLANT", help=f"one of: {', '.join(PLANTS)}")
    lin.add_argument("--json", action="store_true",
                     help='print {"A":..,"B":..,"C":..,"D":..,"states":[..]} as one JSON line')
    lin.set_defaults(func=cmd_linearize)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
