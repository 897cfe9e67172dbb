#!/usr/bin/env python3
"""Fuzz the C link-layer frame parser (UART deframer, CAN reassembly, dispatch).

Uses libFuzzer (clang -fsanitize=fuzzer,address,undefined) when it works here,
else a long randomised run of the same driver built with the sanitizers.
Reports executions and crashes; exits 1 when a crash was found.

    .venv/bin/python fuzz/run_fuzz.py --seconds 60
"""

from __future__ import annotations

import argparse
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = ROOT / "firmware_templates" / "link"
DRIVER = ROOT / "fuzz" / "fuzz_link.c"
FLAGS = ["-std=c99", "-g", "-O1", "-Wall", "-Wextra", "-Werror", f"-I{LINK}"]
SAN = "address,undefined"


def _seed_corpus(corpus: Path) -> None:
    sys.path.insert(0, str(ROOT))
    from annfw.hil import can_layout
    from annfw.hil.protocol import Message, encode_frame

    rng = random.Random(0)
    corpus.mkdir(parents=True, exist_ok=True)
    for i in range(64):
        msgs = [Message(rng.randrange(1, 10), rng.randrange(65536), rng.randbytes(rng.randrange(0, 121)))
                for _ in range(rng.randrange(1, 6))]
        (corpus / f"uart{i}").write_bytes(b"\x00" + b"".join(encode_frame(m) for m in msgs))
        can_bytes = bytearray(b"\x01")
        for m in msgs:
            for arb, data in can_layout.segment(m):
                can_bytes += bytes([arb & 0xFF, arb >> 8, len(data)]) + data
        (corpus / f"can{i}").write_bytes(bytes(can_bytes))


def libfuzzer_works(cc: str, tmp: Path) -> bool:
    src = tmp / "probe.c"
    src.write_text("#include <stddef.h>\n#include <stdint.h>\n"
                   "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n)"
                   "{(void)d;(void)n;return 0;}\n")
    r = subprocess.run([cc, "-fsanitize=fuzzer", str(src), "-o", str(tmp / "probe")],
                       capture_output=True)
    return r.returncode == 0


def run_libfuzzer(cc: str, tmp: Path, seconds: int, jobs: int) -> tuple[int, int, str]:
    exe = tmp / "fuzz_link"
    subprocess.run([cc, *FLAGS, f"-fsanitize=fuzzer,{SAN}", str(DRIVER), str(LINK / "annfw_link.c"),
                    "-o", str(exe)], check=True)
    corpus = ROOT / "fuzz" / "corpus"
    if not corpus.exists():
        _seed_corpus(corpus)
    work = tmp / "corpus"
    shutil.copytree(corpus, work)
    artifacts = ROOT / "fuzz" / "artifacts"
    artifacts.mkdir(exist_ok=True)
    cmd = [str(exe), str(work), f"-max_total_time={seconds}", "-print_final_stats=1",
           f"-artifact_prefix={artifacts}/", "-max_len=2048"]
    if jobs > 1:
        cmd += [f"-jobs={jobs}", f"-workers={jobs}"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 120)
    log = r.stdout + r.stderr
    execs = sum(int(x) for x in re.findall(r"stat::number_of_executed_units:\s*(\d+)", log))
    crashes = len(list(artifacts.glob("crash-*"))) + len(list(artifacts.glob("leak-*")))
    if r.returncode != 0 and crashes == 0:
        crashes = 1
    return execs, crashes, log


def run_standalone(tmp: Path, seconds: int) -> tuple[int, int, str]:
    cc = "clang" if shutil.which("clang") else "gcc"
    exe = tmp / "fuzz_standalone"
    subprocess.run([cc, *FLAGS, "-DFUZZ_STANDALONE", f"-fsanitize={SAN}", "-fno-sanitize-recover=all",
                    str(DRIVER), str(LINK / "annfw_link.c"), "-o", str(exe)], check=True)
    execs = crashes = 0
    log = ""
    deadline = time.monotonic() + seconds
    seed = 1
    while time.monotonic() < deadline:
        r = subprocess.run([str(exe), "20000", str(seed)], capture_output=True, text=True, timeout=600)
        seed += 1
        if r.returncode != 0:
            crashes += 1
            log += r.stderr[-2000:]
        else:
            execs += 20000
    return execs, crashes, log


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=int, default=60)
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--standalone", action="store_true", help="skip libFuzzer")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        use_lf = not a.standalone and shutil.which("clang") and libfuzzer_works("clang", tmp)
        if use_lf:
            execs, crashes, log = run_libfuzzer("clang", tmp, a.seconds, a.jobs)
            engine = "libFuzzer"
        else:
            execs, crashes, log = run_standalone(tmp, a.seconds)
            engine = "randomised run"
    print(f"engine: {engine}\nseconds: {a.seconds}\nexecutions: {execs}\ncrashes: {crashes}")
    if crashes:
        print(log[-4000:], file=sys.stderr)
    return 1 if crashes else 0


if __name__ == "__main__":
    sys.exit(main())
