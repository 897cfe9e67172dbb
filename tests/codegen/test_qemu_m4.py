"""Cortex-M4 target: build with arm-none-eabi-gcc, run in qemu-system-arm -M mps2-an386.

The runner below is a plain int main(void) on fread(stdin)/fwrite(stdout); the
same file is built for the host and for the M4 and must give the same bytes.
"""

from __future__ import annotations

import random
import shutil
import socket
import subprocess
import threading
import time

import pytest

from annfw.errors import BuildError
from annfw.codegen.targets import qemu_m4

pytestmark = pytest.mark.skipif(
    bool(qemu_m4.missing_tools()),
    reason=f"Cortex-M4 target needs {', '.join(qemu_m4.missing_tools())} "
    "(Debian: gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)",
)

RECORD_IN = 24
RECORD_OUT = 8

# 24-byte records in: 12 int16; 8 bytes out: int32 sum of products of pairs, crc-ish hash.
RUNNER = r"""
#include <stdint.h>
#include <stdio.h>

int main(void)
{
    unsigned char rec[24];
    unsigned long n = 0;
    while (fread(rec, sizeof rec, 1, stdin) == 1) {
        int32_t acc = 0;
        uint32_t h = 2166136261u;
        unsigned char out[8];
        size_t i;
        for (i = 0; i < sizeof rec; i += 4) {
            int16_t a = (int16_t)(uint16_t)(rec[i] | (rec[i + 1] << 8));
            int16_t b = (int16_t)(uint16_t)(rec[i + 2] | (rec[i + 3] << 8));
            acc += (int32_t)a * b;
        }
        for (i = 0; i < sizeof rec; i++) {
            h = (h ^ rec[i]) * 16777619u;
        }
        for (i = 0; i < 4; i++) {
            out[i] = (unsigned char)(((uint32_t)acc >> (8 * i)) & 0xFFu);
            out[4 + i] = (unsigned char)((h >> (8 * i)) & 0xFFu);
        }
        if (fwrite(out, sizeof out, 1, stdout) != 1) {
            return 1;
        }
        n++;
    }
    fprintf(stderr, "records %lu\n", n);
    return 0;
}
"""


def expected(data: bytes) -> bytes:
    out = bytearray()
    for k in range(len(data) // RECORD_IN):
        rec = data[k * RECORD_IN:(k + 1) * RECORD_IN]
        acc = 0
        for i in range(0, RECORD_IN, 4):
            a = int.from_bytes(rec[i:i + 2], "little", signed=True)
            b = int.from_bytes(rec[i + 2:i + 4], "little", signed=True)
            acc += a * b
        h = 2166136261
        for c in rec:
            h = ((h ^ c) * 16777619) & 0xFFFFFFFF
        out += (acc & 0xFFFFFFFF).to_bytes(4, "little") + h.to_bytes(4, "little")
    return bytes(out)


@pytest.fixture(scope="module")
def runner_src(tmp_path_factory):
    d = tmp_path_factory.mktemp("runner")
    src = d / "runner.c"
    src.write_text(RUNNER)
    return src


@pytest.fixture(scope="module")
def elfs(runner_src, tmp_path_factory):
    d = tmp_path_factory.mktemp("build")
    return {fa: qemu_m4.build_elf([runner_src], [], d / fa, float_abi=fa) for fa in ("soft", "hard")}


def random_records(n: int, seed: int = 6) -> bytes:
    rng = random.Random(seed)
    return bytes(rng.getrandbits(8) for _ in range(n * RECORD_IN))


@pytest.mark.parametrize("float_abi", ["soft", "hard"])
def test_runner_matches_host_and_python(elfs, runner_src, tmp_path, float_abi):
    data = random_records(3000)
    out = qemu_m4.run_elf(elfs[float_abi], data, timeout=60)
    assert out == expected(data)
    if shutil.which("gcc"):
        host = tmp_path / "runner_host"
        subprocess.run(["gcc", *qemu_m4.STRICT_FLAGS, "-O2", str(runner_src), "-o", str(host)], check=True)
        host_out = subprocess.run([str(host)], input=data, capture_output=True, check=True).stdout
        assert out == host_out


def test_eof_partial_record_and_stderr(elfs):
    data = random_records(5)
    res = qemu_m4.run_elf_full(elfs["soft"], data + b"\x01\x02\x03", timeout=30)
    assert res.stdout == expected(data)
    assert b"records 5" in res.stderr
    assert qemu_m4.run_elf(elfs["soft"], b"", timeout=30) == b""


def test_large_block_goes_through(elfs):
    """10^5 vectors of 24 bytes in, 8 out (throughput is reported, not asserted)."""
    data = random_records(1000) * 100
    t0 = time.perf_counter()
    out = qemu_m4.run_elf(elfs["hard"], data, timeout=120)
    dt = time.perf_counter() - t0
    assert out == expected(data[: 1000 * RECORD_IN]) * 100
    print(f"\n1e5 vectors through QEMU in {dt:.2f} s ({1e5 / dt:,.0f} vectors/s)")


def test_exit_status_and_fault_raise(tmp_path):
    src = tmp_path / "bad.c"
    src.write_text(
        "#include <stdio.h>\n"
        "int main(void)\n{\n    int c = getchar();\n"
        "    if (c == 'f') {\n        __asm__ volatile(\"udf #0\");\n    }\n"
        "    return c == EOF ? 0 : 7;\n}\n"
    )
    elf = qemu_m4.build_elf([src], [], tmp_path / "b")
    assert qemu_m4.run_elf(elf, b"") == b""
    with pytest.raises(BuildError, match="status 7"):
        qemu_m4.run_elf(elf, b"x")
    with pytest.raises(BuildError, match="unhandled exception"):
        qemu_m4.run_elf(elf, b"f", timeout=30)


def test_timeout_raises(tmp_path):
    src = tmp_path / "spin.c"
    src.write_text("int main(void)\n{\n    for (;;) {\n    }\n}\n")
    elf = qemu_m4.build_elf([src], [], tmp_path / "b")
    with pytest.raises(BuildError, match="did not finish"):
        qemu_m4.run_elf(elf, b"", timeout=1.5)


def test_strict_flags_reject_warnings(tmp_path):
    src = tmp_path / "warn.c"
    src.write_text("#include <stdint.h>\nint main(void)\n{\n    int32_t x = 70000;\n"
                   "    int16_t y = x;\n    return y;\n}\n")
    with pytest.raises(BuildError, match="Wconversion|conversion"):
        qemu_m4.build_elf([src], [], tmp_path / "b")
    with pytest.raises(BuildError, match="float_abi"):
        qemu_m4.build_elf([src], [], tmp_path / "b", float_abi="fast")


def test_sizes_from_elf(elfs):
    elf = elfs["soft"]
    syms = qemu_m4.symbol_sizes(elf)
    assert syms["main"]["region"] == "flash" and syms["main"]["size"] > 20
    assert syms["annfw_vector_table"]["size"] == 4 * 48
    objs = qemu_m4.object_sizes(elf.with_suffix(".map"))
    runner = [v for k, v in objs.items() if k.endswith("obj/runner.o")]
    assert runner and runner[0]["flash"] >= syms["main"]["size"]
    total = qemu_m4.elf_sizes(elf)
    assert 0 < total["flash"] - sum(v["flash"] for v in objs.values()) < 64


PORTS = qemu_m4.PORTS_DIR

LOOP_APP = r"""
#include <stdio.h>
#include "port.h"
extern volatile uint32_t annfw_loop_overruns;
static unsigned long steps;
static volatile unsigned long echoed;
static volatile unsigned long echo_target = ECHO_BYTES;
void app_init(void)
{
}
int app_step(uint32_t tick)
{
    unsigned char buf[16];
    size_t n = port_link_read(buf, sizeof buf);
    size_t i;
    for (i = 0; i < n; i++) {
        buf[i] = (unsigned char)(buf[i] + 1u);
    }
    if (n) {
        port_link_write(buf, n);
        echoed += n;
    }
    steps++;
    /* stop after STOP_TICK ticks once ECHO_BYTES bytes went through (at most 30 s) */
    if ((tick >= STOP_TICK && echoed >= echo_target) || tick >= 30u * 400u) {
        printf("steps %lu ticks %lu overflows %lu\n", steps, (unsigned long)tick,
               (unsigned long)port_link_overflows());
        return 1;
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def loop_elf(tmp_path_factory):
    d = tmp_path_factory.mktemp("loop")
    app = d / "app.c"
    app.write_text(LOOP_APP)
    srcs = [app, PORTS / "loop_400hz.c", PORTS / "cortex_m" / "port_cortex_m.c",
            PORTS / "cortex_m" / "uart_cmsdk.c"]
    return qemu_m4.build_elf(srcs, [], d / "b", defines=["STOP_TICK=40u", "ECHO_BYTES=0u"])


@pytest.fixture(scope="module")
def echo_elf(tmp_path_factory):
    d = tmp_path_factory.mktemp("echo")
    app = d / "app.c"
    app.write_text(LOOP_APP)
    srcs = [app, PORTS / "loop_400hz.c", PORTS / "cortex_m" / "port_cortex_m.c",
            PORTS / "cortex_m" / "uart_cmsdk.c"]
    return qemu_m4.build_elf(srcs, [], d / "b", defines=["STOP_TICK=4u", "ECHO_BYTES=3u"])


def test_400hz_loop_runs_on_systick(loop_elf):
    res = qemu_m4.run_elf_full(loop_elf, b"", timeout=30)
    assert res.stdout.startswith(b"steps ")
    steps, ticks = int(res.stdout.split()[1]), int(res.stdout.split()[3])
    assert ticks >= 40 and 1 <= steps <= ticks


def test_uart_echo_over_tcp(echo_elf):
    """UART0 on a loopback TCP socket (nodelay): bytes in through the RX IRQ ring, out polled."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    srv.settimeout(20)
    port = srv.getsockname()[1]
    result = {}

    def run():
        try:
            result["res"] = qemu_m4.run_elf_full(echo_elf, b"", timeout=40,
                                                 serial=f"tcp:127.0.0.1:{port},nodelay=on")
        except BuildError as exc:  # pragma: no cover - reported below
            result["err"] = exc

    th = threading.Thread(target=run)
    th.start()
    try:
        conn, _ = srv.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(10)
        conn.sendall(b"HAL")
        got = b""
        while len(got) < 3:
            chunk = conn.recv(16)
            if not chunk:
                break
            got += chunk
        conn.close()
    finally:
        th.join(timeout=40)
        srv.close()
    assert "err" not in result, result.get("err")
    assert got == b"IBM"
    assert b"overflows 0" in result["res"].stdout


def test_host_port_builds(tmp_path):
    if not shutil.which("gcc"):
        pytest.skip("no host gcc")
    app = tmp_path / "app.c"
    app.write_text(LOOP_APP)
    exe = tmp_path / "loop_host"
    subprocess.run(["gcc", *qemu_m4.STRICT_FLAGS, "-O2", "-DSTOP_TICK=4u", "-DECHO_BYTES=0u", f"-I{PORTS}", str(app),
                    str(PORTS / "loop_400hz.c"), str(PORTS / "host" / "port_host.c"), "-o", str(exe)],
                   check=True)
    out = subprocess.run([str(exe)], stdin=subprocess.DEVNULL, capture_output=True, timeout=10).stdout
    assert out.startswith(b"steps ")


def test_verify_mlp_on_m4(tmp_path):
    """annfw verify --target qemu-m4: the generated MLP, bit-exact inside QEMU (small count)."""
    from pathlib import Path

    from annfw.codegen.cli_codegen import generate_model
    from annfw.codegen.plan import plan_model
    from annfw.codegen.targets import get_target
    from annfw.codegen.verify import MlpCheck, run_checks
    from annfw.models.model_file import load_model

    model_path = Path(__file__).resolve().parents[2] / "models" / "eps_identifier_5-5-1.json"
    generate_model(str(model_path), str(tmp_path / "gen"))
    plan = plan_model(load_model(str(model_path)))
    for fa in ("soft", "hard"):
        s = run_checks([MlpCheck(plan)], tmp_path / "gen", 2000, 3, target=get_target("qemu-m4", float_abi=fa))
        assert s["target"] == ("qemu-m4" if fa == "soft" else "qemu-m4-hard")
        assert s["vectors"] >= 2000 and s["mismatches"] == 0


def test_spawn_elf_uart_server(echo_elf):
    """spawn_elf: QEMU listens with UART0 as a TCP server (the HIL side connects, nodelay)."""
    with qemu_m4.spawn_elf(echo_elf) as q:
        assert q.url.startswith("socket://127.0.0.1:")
        conn = socket.create_connection(("127.0.0.1", q.port), timeout=10)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.sendall(b"abc")
        got = b""
        while len(got) < 3:
            chunk = conn.recv(16)
            if not chunk:
                break
            got += chunk
        assert got == b"bcd"
        assert q.wait(40) == 0
        conn.close()
        assert q.stdout_path.read_bytes().startswith(b"steps ")


PIL_APP = r"""
#include <string.h>
#include "port.h"
#include "port_link.h"

static annfw_link_t link;
static const uint8_t sha[32];
static const annfw_link_iofmt_t fmts[4] = {ANNFW_IOFMT(1, 2, 0), ANNFW_IOFMT(1, 2, 0),
                                           ANNFW_IOFMT(1, 2, 0), ANNFW_IOFMT(1, 2, 0)};
static const annfw_link_identity_t ident = {"m4-pil-test", sha, sha, 2, 2, fmts};

static const annfw_link_identity_t *identity(void *ctx)
{
    (void)ctx;
    return &ident;
}

static uint8_t set_mode(void *ctx, uint8_t mode)
{
    (void)ctx;
    (void)mode;
    return ANNFW_OK;
}

/* out0 = 3 in0 + step, out1 = in1 - in0 (mod 2^32) */
static uint8_t pil_step(void *ctx, uint32_t step, const int32_t *in, uint8_t n_in, int32_t *out, uint8_t *n_out)
{
    uint32_t a = n_in > 0u ? (uint32_t)in[0] : 0u;
    uint32_t b = n_in > 1u ? (uint32_t)in[1] : 0u;
    uint32_t o0 = 3u * a + step;
    uint32_t o1 = b - a;
    (void)ctx;
    memcpy(&out[0], &o0, sizeof o0);
    memcpy(&out[1], &o1, sizeof o1);
    *n_out = 2u;
    return ANNFW_OK;
}

int main(void)
{
    static const annfw_link_app_t app = {identity, set_mode, pil_step, 0, 0, 0, 0, 0, 0};
    port_init();
    port_link_attach(&link, &app, 0u, 1000u);
    port_tick_start(1000u);
    annfw_link_announce(&link);
    for (;;) {
        if (port_link_service(&link) == 0u) {
            port_idle();
        }
    }
}
"""


def test_pil_session_against_m4_in_qemu(tmp_path):
    """The C link layer on the M4 (UART0 on TCP, nodelay) answers a hil.LinkSession: PIL steps, bit-exact."""
    pytest.importorskip("serial")
    from annfw.hil.link import LinkSession
    from annfw.hil.protocol import Mode
    from annfw.hil.transport import open_transport

    link_dir = qemu_m4.PORTS_DIR.parent / "link"
    app = tmp_path / "pil_app.c"
    app.write_text(PIL_APP)
    srcs = [app, PORTS / "port_link.c", link_dir / "annfw_link.c", PORTS / "cortex_m" / "port_cortex_m.c",
            PORTS / "cortex_m" / "uart_cmsdk.c"]
    elf = qemu_m4.build_elf(srcs, [link_dir], tmp_path / "b", name="pil")
    rng = random.Random(4)
    with qemu_m4.spawn_elf(elf) as q:
        transport = open_transport(serial=q.url)
        try:
            session = LinkSession(transport, timeout=2.0)
            ident = session.handshake()
            assert len(ident.inputs) == 2 and len(ident.outputs) == 2 and ident.fw_version == "m4-pil-test"
            session.set_mode(Mode.PIL)
            n = 200
            t0 = time.perf_counter()
            for k in range(n):
                a, b = rng.randint(-2**31, 2**31 - 1), rng.randint(-2**31, 2**31 - 1)
                r = session.pil_step(k, (a, b))
                want = [(3 * a + k) & 0xFFFFFFFF, (b - a) & 0xFFFFFFFF]
                assert [v & 0xFFFFFFFF for v in r.values] == want
            dt = time.perf_counter() - t0
            print(f"\nPIL against the M4 in QEMU: {n / dt:,.0f} steps/s")
        finally:
            transport.close()


def test_verify_cli_target_qemu_m4(tmp_path, capsys):
    """annfw verify --target qemu-m4 --json: the host's summary plus target."""
    import json
    from pathlib import Path

    from annfw.cli import main

    model = Path(__file__).resolve().parents[2] / "models" / "eps_identifier_5-5-1.json"
    assert main(["generate", str(model), "-o", str(tmp_path / "gen")]) == 0
    capsys.readouterr()
    assert main(["verify", str(model), "--source", str(tmp_path / "gen"), "--target", "qemu-m4",
                 "--vectors", "1500", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["target"] == "qemu-m4" and doc["mismatches"] == 0 and doc["vectors"] >= 1500
