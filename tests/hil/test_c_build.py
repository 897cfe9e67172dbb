"""The C link layer compiles warning-free with gcc and clang in every configuration,
and survives garbage under AddressSanitizer/UBSan."""

from __future__ import annotations

import random
import shutil
import subprocess

import pytest

from annfw.hil import can_layout
from annfw.hil.protocol import Message, MsgType, encode_frame

from .conftest import LINK_DIR, STRICT, build_target

CONFIGS = [[], ["-DANNFW_LINK_ENABLE_CAN=0"], ["-DANNFW_LINK_ENABLE_UART=0"],
           ["-DANNFW_LINK_MAX_PAYLOAD=108"], ["-O2"], ["-Os", "-DNDEBUG"]]


@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_strict_compile(cc: str, tmp_path) -> None:
    if shutil.which(cc) is None:
        pytest.skip(f"{cc} not installed")
    for extra in CONFIGS:
        r = subprocess.run([cc, *STRICT, "-Wcast-qual", "-Wstrict-prototypes", *extra, "-c",
                            str(LINK_DIR / "annfw_link.c"), "-o", str(tmp_path / "l.o")],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, (extra, r.stderr)


def test_state_is_small(tmp_path) -> None:
    src = tmp_path / "sz.c"
    src.write_text('#include "annfw_link.h"\n#include <stdio.h>\n'
                   'int main(void){printf("%u\\n",(unsigned)sizeof(annfw_link_t));return 0;}\n')
    subprocess.run(["gcc", f"-I{LINK_DIR}", str(src), "-o", str(tmp_path / "sz")], check=True)
    size = int(subprocess.run([str(tmp_path / "sz")], capture_output=True, text=True).stdout)
    assert size <= 640  # both ports, 64-bit host pointers


def test_no_mutable_globals(tmp_path) -> None:
    obj = tmp_path / "l.o"
    subprocess.run(["gcc", "-std=c99", "-O2", "-c", str(LINK_DIR / "annfw_link.c"), "-o", str(obj)], check=True)
    out = subprocess.run(["nm", str(obj)], capture_output=True, text=True).stdout
    kinds = {line.split()[-2] for line in out.splitlines() if len(line.split()) >= 2}
    assert not kinds & {"D", "d", "B", "b", "C"}, out  # only text and read-only data
    assert "malloc" not in out


def test_sanitized_target_survives_garbage(tmp_path) -> None:
    if shutil.which("clang") is None:
        pytest.skip("clang not installed")
    exe = build_target(tmp_path, "clang", ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g"])
    rng = random.Random(8)
    data = bytearray()
    for _ in range(1500):
        m = Message(rng.randrange(256), rng.randrange(65536), rng.randbytes(rng.randrange(0, 121)))
        f = bytearray(encode_frame(m))
        if rng.random() < 0.3:
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
        data += f
        if rng.random() < 0.05:
            data += rng.randbytes(rng.randrange(1, 300))
    r = subprocess.run([str(exe), "serve"], input=bytes(data), capture_output=True, timeout=60)
    assert r.returncode == 0, r.stderr.decode()[-2000:]
    lines = bytearray()
    for _ in range(1000):
        m = Message(rng.choice([1, 2, 3, 5, 6, 7, 8, 0x55]), rng.randrange(65536), rng.randbytes(rng.randrange(0, 121)))
        for arb, d in can_layout.segment(m):
            if rng.random() < 0.05:
                continue
            lines += f"{arb:03X} {len(d)} {d.hex()}\n".encode()
        if rng.random() < 0.05:
            lines += b"zz 9 nonsense\n"
    r = subprocess.run([str(exe), "serve", "can"], input=bytes(lines), capture_output=True, timeout=60)
    assert r.returncode == 0, r.stderr.decode()[-2000:]
    assert r.stdout.count(b"\n") > 500  # it answered
