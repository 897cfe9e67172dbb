"""The A2L file (ASAM MCD-2 MC 1.7) of a board's firmware, and the XCP identification ROM.

``xcp_files(fw, files)`` takes the rendered firmware (``render_firmware``) and returns three more
files: ``NAME.a2l``, and ``annfw_xcp_rom.c``/``.h``, the read-only segment 2 of the XCP slave (EPK,
name, A2L file name and the A2L text itself, so that ``xcp-fetch-a2l`` can UPLOAD it).  The address
map is docs/xcp.md's: every ECU address is segment-relative, the address extension names the
segment (0: the ``annfw_drive_t`` instance, 1: the calibration page ``annfw_cal_t``, 2: the ROM)
and the address is the ``offsetof`` in it, computed from the rendered headers by
:mod:`annfw.codegen.c_layout` and checked at compile time by ``annfw_xcp_rom.c`` on every target.
The Q formats come from the same headers' ``#define``s, so the COMPU_METHODs cannot drift from the C.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from fractions import Fraction

from annfw import __version__

from . import c_layout

from .render_xcp import CAN_ID_CMD, CAN_ID_RES, MAX_CTO, MAX_DAQ, MAX_DTO, ROM_A2L_OFF, ROM_A2LNAME_OFF, can_ids  # noqa: F401
from .render_xcp import ETH_PORT as TCP_PORT
from .render_xcp import MAX_ENTRY_SIZE as MAX_ODT_ENTRY_SIZE
from .render_xcp import ROM_EPK_LEN, ROM_NAME_OFF, comm_prescaler
from .render_xcp import time_unit as _xcp_time_unit

ROM_NAME_LEN = ROM_A2LNAME_OFF - ROM_NAME_OFF
ROM_A2LNAME_LEN = ROM_A2L_OFF - ROM_A2LNAME_OFF

EXT_DRIVE, EXT_CAL, EXT_ROM = 0, 1, 2

# XCP parameters of the slave (codegen/render_xcp.py, firmware_templates/xcp, docs/xcp.md)
XCP_VERSION = 0x0100
CAN_EXT_FLAG = 0x80000000      # XCP on CAN: bit 31 of an A2L CAN id marks a 29-bit identifier
SXI_BAUD = 921600
# every optional command the slave (firmware_templates/xcp/annfw_xcp.c) answers
OPTIONAL_CMDS = ("GET_COMM_MODE_INFO", "GET_ID", "SET_MTA", "UPLOAD", "SHORT_UPLOAD", "BUILD_CHECKSUM",
                 "DOWNLOAD", "DOWNLOAD_NEXT", "DOWNLOAD_MAX", "SHORT_DOWNLOAD", "CLEAR_DAQ_LIST", "SET_DAQ_PTR",
                 "WRITE_DAQ", "SET_DAQ_LIST_MODE", "GET_DAQ_LIST_MODE", "START_STOP_DAQ_LIST", "START_STOP_SYNCH",
                 "GET_DAQ_CLOCK", "GET_DAQ_PROCESSOR_INFO", "GET_DAQ_RESOLUTION_INFO", "GET_DAQ_EVENT_INFO",
                 "FREE_DAQ", "ALLOC_DAQ", "ALLOC_ODT", "ALLOC_ODT_ENTRY")

_A2L_TYPE = {"int8_t": "SBYTE", "uint8_t": "UBYTE", "int16_t": "SWORD", "uint16_t": "UWORD",
             "int32_t": "SLONG", "uint32_t": "ULONG", "int64_t": "A_INT64", "uint64_t": "A_UINT64"}
_RANGE = {t: ((-(2 ** (8 * n - 1)), 2 ** (8 * n - 1) - 1) if t[0] == "i" else (0, 2 ** (8 * n) - 1))
          for t, n in (("int8_t", 1), ("uint8_t", 1), ("int16_t", 2), ("uint16_t", 2), ("int32_t", 4),
                       ("uint32_t", 4), ("int64_t", 8), ("uint64_t", 8))}

DRIVE_STATES = ("DISARMED", "ALIGN", "HOMING", "RUN", "FAULT")


@dataclass(frozen=True)
class Signal:
    """One MEASUREMENT or CHARACTERISTIC: phys = (raw + offset) * factor."""
    name: str
    text: str
    ext: int
    path: str          # the member path in the segment's struct
    ctype: str
    address: int
    factor: Fraction
    unit: str
    offset: int = 0
    lo: float | None = None     # physical limits (default: the type's range)
    hi: float | None = None
    vtab: tuple[str, ...] | None = None


def epk(board_sha256: str, model_sha256: str | None, version: str = __version__) -> str:
    """The build's identity: 32 hex digits of SHA-256 over the board's and the model's file hashes and
    annfw's version (the model is the controller's, or empty for a PID board)."""
    h = hashlib.sha256(f"annfw-epk/1\nboard {board_sha256}\nmodel {model_sha256 or '-'}\n"
                       f"annfw {version}\n".encode())
    return h.hexdigest()[:ROM_EPK_LEN]


def define(texts: list[str], name: str) -> int:
    """The integer value of ``#define NAME value`` in the rendered headers."""
    for t in texts:
        m = re.search(rf"^#define\s+{name}\s+\(?(-?\w+)\)?", t, re.M)
        if m:
            return int(m.group(1), 0)
    raise c_layout.LayoutError(f"no #define {name} in the rendered headers")


def _fmt(x: Fraction | float) -> str:
    v = float(x)
    return repr(v) if v != int(v) or abs(v) >= 1e16 else f"{int(v)}"


def _cm_name(s: Signal) -> str:
    if s.vtab:
        return f"CM_{s.name}"
    f = s.factor
    key = f"{f.numerator}_{f.denominator}" + (f"_o{s.offset}".replace("-", "m") if s.offset else "")
    if len(key) > 24:   # an unwieldy scale: named after its signal
        return f"CM_{s.name}"
    return f"CM_{key}_{re.sub(r'[^A-Za-z0-9]', '', s.unit) or 'none'}"


def _limits(s: Signal) -> tuple[str, str]:
    lo_r, hi_r = _RANGE[s.ctype]
    lo = s.lo if s.lo is not None else float((lo_r + s.offset) * s.factor)
    hi = s.hi if s.hi is not None else float((hi_r + s.offset) * s.factor)
    return _fmt(lo), _fmt(hi)


class _Drive:
    """The rendered headers of one board and the two ABIs' layouts of them."""

    def __init__(self, files: dict[str, tuple[str, str]]):
        self.texts = [t for n, (_, t) in sorted(files.items()) if n.endswith(".h")]
        self.lays = {abi: c_layout.layouts(self.texts, abi) for abi in c_layout.ABIS}

    def at(self, struct: str, path: str) -> tuple[int, str]:
        res = {abi: c_layout.resolve(self.lays[abi], struct, path) for abi in c_layout.ABIS}
        if len(set(res.values())) != 1:
            raise c_layout.LayoutError(
                f"{struct}.{path}: the offset differs between the host and Cortex-M ({res}); keep pointer "
                f"members after every field the A2L addresses")
        return res["ilp32"]

    def has(self, struct: str, member: str) -> bool:
        lay = self.lays["ilp32"].get(struct)
        return lay is not None and any(m.name == member for m in lay.members)

    def size(self, struct: str) -> int:
        """The smaller of the two ABIs' sizes (a pointer member makes the host's larger): the segment
        length the A2L may claim on every target."""
        return min(self.lays[abi][struct].size for abi in c_layout.ABIS)


def _drive_of(files: "dict[str, tuple[str, str]] | _Drive") -> "_Drive":
    """The rendered headers' layouts (computed once per rendering: callers may pass them on)."""
    return files if isinstance(files, _Drive) else _Drive(files)


def measurements(fw, files: "dict[str, tuple[str, str]] | _Drive") -> list[Signal]:
    """The MEASUREMENTs of a board's firmware (ext 0, the drive's state), docs/xcp.md."""
    d = _drive_of(files)
    fa = define(d.texts, "ANNFW_ANGLE_FRAC")
    uf = define(d.texts, "ANNFW_U_FRAC")
    sf = define(d.texts, "ENCODER_SPEED_FRAC")
    drive = "annfw_drive_t"
    out: list[Signal] = []
    b = fw.board

    def m(name, text, path, factor, unit, **kw):
        off, ctype = d.at(drive, path)
        out.append(Signal(name, text, EXT_DRIVE, path, ctype, off, Fraction(factor), unit, **kw))

    ang = Fraction(1, 2**fa)
    m("rack_angle", "steering angle the control step measured", "meas_angle", ang, "deg",
      lo=b.steer_min_deg - 90.0, hi=b.steer_max_deg + 90.0)
    m("reference_angle", "steering reference", "reference", ang, "deg")
    m("command_v", "average phase voltage command of this control step", "u_cmd", Fraction(1, 2**uf), "V")
    m("command_applied_v", "command applied at the previous control step (the ANN's u(k-1))", "u_applied",
      Fraction(1, 2**uf), "V")
    m("phase_current_a", "phase current the control step read", "meas_current_ma", Fraction(1, 1000), "A")
    m("speed_rpm", "mechanical motor speed (motor sense)", "enc.speed", Fraction(1, 2**sf), "rpm")
    m("drive_state", "supervisor state", "state", 1, "", vtab=DRIVE_STATES)
    m("drive_fault", "fault bits: 1 HW, 2 watchdog, 4 sensor, 8 homing", "fault", 1, "")
    m("control_step_count", "control steps since annfw_drive_init (every step increments it first)",
      "control_step_count", 1, "")
    m("cal_applied_step", "control_step_count of the step at which the last calibration write took effect",
      "cal_applied_step", 1, "")
    m("encoder_errors", "illegal transitions and out-of-range counter values (saturating)", "enc.errors", 1, "")
    pid_path = "ctrl" if fw.mlp is None else ("pid" if d.has(drive, "pid") else None)
    if pid_path is not None:
        acc = define(d.texts, "PID_ACC_FRAC")
        m("pid_integrator", "the PID's integral term K2 * int(e) dt", f"{pid_path}.i_acc", Fraction(1, 2**acc), "V")
        m("pid_derivative", "the PID's filtered derivative term", f"{pid_path}.d_acc", Fraction(1, 2**acc), "V")
    if fw.mlp is not None:
        p = fw.mlp
        name = p.name
        for s in p.signals.values() if isinstance(p.signals, dict) else p.signals:
            hist = getattr(s, "history", 0)
            if not hist or not d.has(f"{name}_state_t", f"{s.name}_hist"):
                continue
            centre = getattr(s, "centre", 0) or 0
            for k in range(hist):
                m(f"ann_{s.name}_{k + 1}", f"ANN input {s.name}(t-{k + 1}) (delay line, newest first)",
                  f"ctrl.{s.name}_hist[{k}]", Fraction(1, 2**s.frac), s.unit or "", offset=int(centre))
    return out


def characteristics(fw, files: "dict[str, tuple[str, str]] | _Drive") -> list[Signal]:
    """The CHARACTERISTICs (ext 1, the calibration page) of a board with a [calibration] table."""
    try:
        from . import calibration
    except ImportError:
        return []
    fields = calibration.calibration_fields(fw)
    if not fields:
        return []
    d = _drive_of(files)
    out = []
    for f in fields:
        off, ctype = d.at("annfw_cal_t", f.c_field)
        if off != f.offset or ctype != f.ctype:
            raise c_layout.LayoutError(f"annfw_cal_t.{f.c_field}: the calibration plan says offset {f.offset} "
                                       f"{f.ctype}, the rendered header {off} {ctype}")
        # the exact scale (a power of two over the loop rate at most): the float's nearest small fraction
        fac = f.factor if isinstance(f.factor, Fraction) else Fraction(f.factor).limit_denominator(10**15)
        out.append(Signal(f.name, f.text if hasattr(f, "text") else f.name, EXT_CAL, f.c_field, ctype, off, fac,
                          f.unit, lo=float(f.raw_min * fac), hi=float(f.raw_max * fac)))
    return out


# ----------------------------------------------------------------------------------- A2ML (XCP)
# The subset of the XCP 1.x IF_DATA meta language this file uses, written out in full so that any
# A2L reader (CANape, INCA, pya2ldb, pyxcp) can parse the IF_DATA blocks.
A2ML = """\
    /begin A2ML
      struct Protocol_Layer {
        uint;  /* XCP protocol layer version */
        uint; uint; uint; uint; uint; uint; uint;  /* T1 .. T7 [ms] */
        uchar; /* MAX_CTO */
        uint;  /* MAX_DTO */
        enum { "BYTE_ORDER_MSB_LAST" = 0, "BYTE_ORDER_MSB_FIRST" = 1 };
        enum { "ADDRESS_GRANULARITY_BYTE" = 1, "ADDRESS_GRANULARITY_WORD" = 2, "ADDRESS_GRANULARITY_DWORD" = 4 };
        taggedstruct {
          ("OPTIONAL_CMD" enum {
            "GET_COMM_MODE_INFO" = 0xFB, "GET_ID" = 0xFA, "SET_REQUEST" = 0xF9, "GET_SEED" = 0xF8,
            "UNLOCK" = 0xF7, "SET_MTA" = 0xF6, "UPLOAD" = 0xF5, "SHORT_UPLOAD" = 0xF4,
            "BUILD_CHECKSUM" = 0xF3, "TRANSPORT_LAYER_CMD" = 0xF2, "USER_CMD" = 0xF1, "DOWNLOAD" = 0xF0,
            "DOWNLOAD_NEXT" = 0xEF, "DOWNLOAD_MAX" = 0xEE, "SHORT_DOWNLOAD" = 0xED, "MODIFY_BITS" = 0xEC,
            "SET_CAL_PAGE" = 0xEB, "GET_CAL_PAGE" = 0xEA, "GET_PAG_PROCESSOR_INFO" = 0xE9,
            "GET_SEGMENT_INFO" = 0xE8, "GET_PAGE_INFO" = 0xE7, "SET_SEGMENT_MODE" = 0xE6,
            "GET_SEGMENT_MODE" = 0xE5, "COPY_CAL_PAGE" = 0xE4, "CLEAR_DAQ_LIST" = 0xE3,
            "SET_DAQ_PTR" = 0xE2, "WRITE_DAQ" = 0xE1, "SET_DAQ_LIST_MODE" = 0xE0,
            "GET_DAQ_LIST_MODE" = 0xDF, "START_STOP_DAQ_LIST" = 0xDE, "START_STOP_SYNCH" = 0xDD,
            "GET_DAQ_CLOCK" = 0xDC, "READ_DAQ" = 0xDB, "GET_DAQ_PROCESSOR_INFO" = 0xDA,
            "GET_DAQ_RESOLUTION_INFO" = 0xD9, "GET_DAQ_LIST_INFO" = 0xD8, "GET_DAQ_EVENT_INFO" = 0xD7,
            "FREE_DAQ" = 0xD6, "ALLOC_DAQ" = 0xD5, "ALLOC_ODT" = 0xD4, "ALLOC_ODT_ENTRY" = 0xD3
          })*;
          "COMMUNICATION_MODE_SUPPORTED" taggedunion {
            "BLOCK" taggedstruct { "SLAVE"; "MASTER" struct { uchar; uchar; }; };
            "INTERLEAVED" uchar;
          };
        };
      };

      struct Daq {
        enum { "STATIC" = 0, "DYNAMIC" = 1 };
        uint;  /* MAX_DAQ */
        uint;  /* MAX_EVENT_CHANNEL */
        uchar; /* MIN_DAQ */
        enum { "OPTIMISATION_TYPE_DEFAULT" = 0, "OPTIMISATION_TYPE_ODT_TYPE_16" = 1,
               "OPTIMISATION_TYPE_ODT_TYPE_32" = 2, "OPTIMISATION_TYPE_ODT_TYPE_64" = 3,
               "OPTIMISATION_TYPE_ODT_TYPE_ALIGNMENT" = 4, "OPTIMISATION_TYPE_MAX_ENTRY_SIZE" = 5 };
        enum { "ADDRESS_EXTENSION_FREE" = 0, "ADDRESS_EXTENSION_ODT" = 1, "ADDRESS_EXTENSION_DAQ" = 3 };
        enum { "IDENTIFICATION_FIELD_TYPE_ABSOLUTE" = 0, "IDENTIFICATION_FIELD_TYPE_RELATIVE_BYTE" = 1,
               "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD" = 2,
               "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD_ALIGNED" = 3 };
        enum { "GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE" = 1, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_WORD" = 2,
               "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DWORD" = 4, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DLONG" = 8 };
        uchar; /* MAX_ODT_ENTRY_SIZE_DAQ */
        enum { "NO_OVERLOAD_INDICATION" = 0, "OVERLOAD_INDICATION_PID" = 1, "OVERLOAD_INDICATION_EVENT" = 2 };
        taggedstruct {
          "PRESCALER_SUPPORTED";
          "RESUME_SUPPORTED";
          block "TIMESTAMP_SUPPORTED" struct {
            uint; /* TIMESTAMP_TICKS */
            enum { "NO_TIME_STAMP" = 0, "SIZE_BYTE" = 1, "SIZE_WORD" = 2, "SIZE_DWORD" = 4 };
            enum { "UNIT_1NS" = 0, "UNIT_10NS" = 1, "UNIT_100NS" = 2, "UNIT_1US" = 3, "UNIT_10US" = 4,
                   "UNIT_100US" = 5, "UNIT_1MS" = 6, "UNIT_10MS" = 7, "UNIT_100MS" = 8, "UNIT_1S" = 9 };
            taggedstruct { "TIMESTAMP_FIXED"; };
          };
          "PID_OFF_SUPPORTED";
          (block "EVENT" struct {
            char[101]; /* EVENT_CHANNEL_NAME */
            char[9];   /* EVENT_CHANNEL_SHORT_NAME */
            uint;      /* EVENT_CHANNEL_NUMBER */
            enum { "DAQ" = 1, "STIM" = 2, "DAQ_STIM" = 3 };
            uchar;     /* MAX_DAQ_LIST */
            uchar;     /* EVENT_CHANNEL_TIME_CYCLE */
            uchar;     /* EVENT_CHANNEL_TIME_UNIT */
            uchar;     /* EVENT_CHANNEL_PRIORITY */
          })*;
        };
      };

      taggedstruct Common_Parameters {
        block "PROTOCOL_LAYER" struct Protocol_Layer;
        block "DAQ" struct Daq;
      };

      struct CAN_Parameters {
        uint; /* XCP on CAN version */
        taggedstruct {
          "CAN_ID_BROADCAST" ulong;
          "CAN_ID_MASTER" ulong;
          "CAN_ID_SLAVE" ulong;
          "BAUDRATE" ulong;
          "MAX_DLC_REQUIRED";
        };
      };

      struct SxI_Parameters {
        uint;  /* XCP on SxI version */
        ulong; /* BAUDRATE */
        enum { "ASYNCH_FULL_DUPLEX_MODE" = 0, "SYNCH_FULL_DUPLEX_MODE_BYTE" = 1,
               "SYNCH_FULL_DUPLEX_MODE_WORD" = 2, "SYNCH_FULL_DUPLEX_MODE_DWORD" = 3,
               "SYNCH_MASTER_SLAVE_MODE_BYTE" = 4, "SYNCH_MASTER_SLAVE_MODE_WORD" = 5,
               "SYNCH_MASTER_SLAVE_MODE_DWORD" = 6 };
        enum { "PARITY_NONE" = 0, "PARITY_ODD" = 1, "PARITY_EVEN" = 2 };
        enum { "ONE_STOP_BIT" = 1, "TWO_STOP_BITS" = 2 };
        taggedstruct { block "FRAMING" struct { uchar; uchar; }; };
        enum { "HEADER_LEN_BYTE" = 0, "HEADER_LEN_CTR_BYTE" = 1, "HEADER_LEN_FILL_BYTE" = 2,
               "HEADER_LEN_WORD" = 3, "HEADER_LEN_CTR_WORD" = 4, "HEADER_LEN_FILL_WORD" = 5 };
        enum { "NO_CHECKSUM" = 0, "CHECKSUM_BYTE" = 1, "CHECKSUM_WORD" = 2 };
      };

      struct TCP_IP_Parameters {
        uint; /* XCP on TCP_IP version */
        uint; /* PORT */
        taggedunion { "HOST_NAME" char[256]; "ADDRESS" char[256]; };
      };

      struct UDP_IP_Parameters {
        uint; /* XCP on UDP_IP version */
        uint; /* PORT */
        taggedunion { "HOST_NAME" char[256]; "ADDRESS" char[256]; };
      };

      block "IF_DATA" taggedunion if_data {
        "XCP" struct {
          taggedstruct Common_Parameters;
          taggedstruct {
            block "XCP_ON_CAN" struct { struct CAN_Parameters; taggedstruct Common_Parameters; };
            block "XCP_ON_SxI" struct { struct SxI_Parameters; taggedstruct Common_Parameters; };
            block "XCP_ON_TCP_IP" struct { struct TCP_IP_Parameters; taggedstruct Common_Parameters; };
            block "XCP_ON_UDP_IP" struct { struct UDP_IP_Parameters; taggedstruct Common_Parameters; };
          };
        };
      };
    /end A2ML
"""


def _protocol_layer(t: str, indent: str) -> str:
    opt = "".join(f"{indent}  OPTIONAL_CMD {c}\n" for c in OPTIONAL_CMDS)
    return (f"{indent}/begin PROTOCOL_LAYER\n"
            f"{indent}  0x{XCP_VERSION:04X} /* XCP protocol layer 1.0 */\n"
            f"{indent}  1000 1000 1000 1000 1000 1000 1000 /* T1 .. T7 [ms] */\n"
            f"{indent}  {MAX_CTO[t]} /* MAX_CTO */\n"
            f"{indent}  {MAX_DTO[t]} /* MAX_DTO */\n"
            f"{indent}  BYTE_ORDER_MSB_LAST\n"
            f"{indent}  ADDRESS_GRANULARITY_BYTE\n"
            f"{opt}"
            f"{indent}/end PROTOCOL_LAYER\n")


def render_a2l(fw, files: "dict[str, tuple[str, str]] | _Drive", a2l_name: str | None = None,
               meas: list[Signal] | None = None, chars: list[Signal] | None = None) -> str:
    """The A2L text of a board's firmware (deterministic: the same board and model give the same bytes)."""
    b = fw.board
    name = re.sub(r"[^A-Za-z0-9_]", "_", b.name)
    model_sha = getattr(b.controller.model, "sha256", None) if b.controller.model is not None else None
    key = epk(b.sha256, model_sha)
    d = _drive_of(files)
    meas = measurements(fw, d) if meas is None else meas
    chars = characteristics(fw, d) if chars is None else chars
    drive_size = d.size("annfw_drive_t")
    cal_size = d.size("annfw_cal_t") if chars else 0
    ctl_cyc, ctl_unit = _xcp_time_unit(1 / Fraction(b.loop_hz))
    presc = comm_prescaler(b.commutation_hz) if b.commutation_hz else 1
    comm_cyc, comm_unit = _xcp_time_unit(presc / Fraction(b.commutation_hz)) if b.commutation_hz else (0, 6)
    L: list[str] = []
    w = L.append
    w(f"/* {a2l_name or name + '.a2l'} - ASAM MCD-2 MC 1.7 description of board \"{b.name}\", "
      f"generated by annfw {__version__}.\n"
      f" * Board file SHA-256: {b.sha256}\n"
      f" * EPK {key}\n"
      f" * Addresses are segment-relative (docs/xcp.md): ECU_ADDRESS_EXTENSION 0 = the annfw_drive_t instance\n"
      f" * (offsetof), 1 = the calibration page annfw_cal_t, 2 = the identification ROM.  The ANN's weights are\n"
      f" * constants in flash: measurable in the generated C and its manifest, not calibratable (a change needs\n"
      f" * a new fixed-point plan and proof: annfw generate).  Do not edit: regenerate with annfw generate --board.\n"
      f" */\n")
    w("ASAP2_VERSION 1 71\n")
    w(f"/begin PROJECT annfw_{name} \"annfw firmware of board {b.name}\"\n")
    w(f"  /begin HEADER \"generated by annfw\"\n    VERSION \"{__version__}\"\n    PROJECT_NO annfw\n  /end HEADER\n")
    w(f"  /begin MODULE {name} \"the composed drive: {fw.controller_name} controller at {b.loop_hz:g} Hz\"\n")
    w(A2ML)
    w("    /begin MOD_COMMON \"\"\n      BYTE_ORDER MSB_LAST\n      ALIGNMENT_BYTE 1\n      ALIGNMENT_WORD 2\n"
      "      ALIGNMENT_LONG 4\n      ALIGNMENT_INT64 8\n      ALIGNMENT_FLOAT32_IEEE 4\n"
      "      ALIGNMENT_FLOAT64_IEEE 8\n    /end MOD_COMMON\n")
    w(f"    /begin MOD_PAR \"{b.name}\"\n"
      f"      VERSION \"annfw {__version__}\"\n"
      f"      ADDR_EPK 0x0 /* segment 2 (the identification ROM), offset 0 */\n"
      f"      EPK \"{key}\"\n"
      f"      SUPPLIER \"annfw\"\n"
      f"      ECU \"{b.name}\"\n"
      f"      CPU_TYPE \"ARM Cortex-M (host build: the simulated target)\"\n"
      f"      NO_OF_INTERFACES 4\n"
      f"      /begin MEMORY_SEGMENT drive_state \"segment 0: the annfw_drive_t instance\" DATA RAM INTERN "
      f"0x0 0x{drive_size:X} -1 -1 -1 -1 -1\n      /end MEMORY_SEGMENT\n")
    if cal_size:
        w(f"      /begin MEMORY_SEGMENT calibration \"segment 1: the calibration page annfw_cal_t\" DATA RAM INTERN "
          f"0x0 0x{cal_size:X} -1 -1 -1 -1 -1\n      /end MEMORY_SEGMENT\n")
    w(f"      SYSTEM_CONSTANT \"ANNFW_ANGLE_FRAC\" \"{define(d.texts, 'ANNFW_ANGLE_FRAC')}\"\n"
      f"      SYSTEM_CONSTANT \"ANNFW_U_FRAC\" \"{define(d.texts, 'ANNFW_U_FRAC')}\"\n"
      f"      SYSTEM_CONSTANT \"XCP_COMM_PRESCALER\" \"{presc}\"\n"
      f"    /end MOD_PAR\n")
    # IF_DATA XCP: the common protocol layer (TCP/UDP figures), DAQ, then each transport with its own limits
    w("    /begin IF_DATA XCP\n")
    w(_protocol_layer("tcp", "      "))
    w(f"      /begin DAQ\n"
      f"        DYNAMIC\n"
      f"        {MAX_DAQ} /* MAX_DAQ */\n"
      f"        2 /* MAX_EVENT_CHANNEL */\n"
      f"        0 /* MIN_DAQ */\n"
      f"        OPTIMISATION_TYPE_DEFAULT\n"
      f"        ADDRESS_EXTENSION_FREE\n"
      f"        IDENTIFICATION_FIELD_TYPE_ABSOLUTE\n"
      f"        GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE\n"
      f"        {MAX_ODT_ENTRY_SIZE} /* MAX_ODT_ENTRY_SIZE_DAQ */\n"
      f"        OVERLOAD_INDICATION_EVENT\n"
      f"        /begin TIMESTAMP_SUPPORTED\n          0x1\n          SIZE_DWORD\n          UNIT_1US\n"
      f"        /end TIMESTAMP_SUPPORTED\n"
      f"        /begin EVENT\n          \"control step {b.loop_hz:g} Hz\"\n          \"control\"\n          0\n"
      f"          DAQ\n          {MAX_DAQ}\n          {ctl_cyc}\n          {ctl_unit}\n          0\n        /end EVENT\n"
      f"        /begin EVENT\n          \"commutation step / {presc}\"\n          \"comm\"\n          1\n"
      f"          DAQ\n          {MAX_DAQ}\n          {comm_cyc}\n          {comm_unit}\n          0\n        /end EVENT\n"
      f"      /end DAQ\n")
    for t, tag in (("tcp", "XCP_ON_TCP_IP"), ("udp", "XCP_ON_UDP_IP")):
        w(f"      /begin {tag}\n        0x{XCP_VERSION:04X}\n        {TCP_PORT}\n        ADDRESS \"127.0.0.1\"\n"
          f"{_protocol_layer(t, '        ')}      /end {tag}\n")
    w(f"      /begin XCP_ON_SxI\n        0x{XCP_VERSION:04X}\n        {SXI_BAUD}\n        ASYNCH_FULL_DUPLEX_MODE\n"
      f"        PARITY_NONE\n        ONE_STOP_BIT\n        HEADER_LEN_CTR_WORD\n        CHECKSUM_WORD\n"
      f"{_protocol_layer('sxi', '        ')}      /end XCP_ON_SxI\n")
    id_cmd, id_res = can_ids(b)   # the board's [xcp] (models/board.py), as in annfw_xcp_cfg.h
    w(f"      /begin XCP_ON_CAN\n        0x{XCP_VERSION:04X}\n"
      f"        CAN_ID_MASTER 0x{id_cmd | CAN_EXT_FLAG:08X} /* 29-bit 0x{id_cmd:08X}: CMD */\n"
      f"        CAN_ID_SLAVE 0x{id_res | CAN_EXT_FLAG:08X} /* 29-bit 0x{id_res:08X}: RES/ERR/EV/DAQ */\n"
      f"        BAUDRATE {int(getattr(b, 'can_bitrate', 0) or 500000)}\n"
      f"{_protocol_layer('can', '        ')}      /end XCP_ON_CAN\n")
    w("    /end IF_DATA\n")
    # conversions
    seen: dict[str, Signal] = {}
    for s in meas + chars:
        seen.setdefault(_cm_name(s), s)
    for cm, s in sorted(seen.items()):
        if s.vtab:
            w(f"    /begin COMPU_METHOD {cm} \"{s.text}\" TAB_VERB \"%.0\" \"{s.unit}\"\n"
              f"      COMPU_TAB_REF VT_{s.name}\n    /end COMPU_METHOD\n")
            continue
        # RAT_FUNC maps physical x to raw: raw = x / factor - offset
        inv = 1 / s.factor
        digits = 0 if s.factor.denominator == 1 else min(9, len(str(s.factor.denominator)))
        w(f"    /begin COMPU_METHOD {cm} \"raw * {s.factor}{f' + {s.offset}' if s.offset else ''}\" RAT_FUNC "
          f"\"%{digits + 8}.{digits}\" \"{s.unit}\"\n"
          f"      COEFFS 0 {_fmt(inv)} {_fmt(-s.offset)} 0 0 1\n    /end COMPU_METHOD\n")
    for s in meas:
        if s.vtab:
            pairs = " ".join(f"{i} \"{v}\"" for i, v in enumerate(s.vtab))
            w(f"    /begin COMPU_VTAB VT_{s.name} \"{s.text}\" TAB_VERB {len(s.vtab)}\n      {pairs}\n"
              f"    /end COMPU_VTAB\n")
    for t in sorted({s.ctype for s in chars}):
        w(f"    /begin RECORD_LAYOUT RL_{_A2L_TYPE[t]}\n      FNC_VALUES 1 {_A2L_TYPE[t]} COLUMN_DIR DIRECT\n"
          f"    /end RECORD_LAYOUT\n")
    for s in meas:
        lo, hi = _limits(s)
        w(f"    /begin MEASUREMENT {s.name} \"{s.text}\"\n"
          f"      {_A2L_TYPE[s.ctype]} {_cm_name(s)} 0 0 {lo} {hi}\n"
          f"      ECU_ADDRESS 0x{s.address:X} /* offsetof(annfw_drive_t, {s.path}) */\n"
          f"      ECU_ADDRESS_EXTENSION {s.ext}\n"
          + (f"      PHYS_UNIT \"{s.unit}\"\n" if s.unit else "")
          + "    /end MEASUREMENT\n")
    for s in chars:
        lo, hi = _limits(s)
        w(f"    /begin CHARACTERISTIC {s.name} \"{s.text}\"\n"
          f"      VALUE 0x{s.address:X} RL_{_A2L_TYPE[s.ctype]} 0 {_cm_name(s)} {lo} {hi}\n"
          f"      ECU_ADDRESS_EXTENSION {s.ext} /* offsetof(annfw_cal_t, {s.path}) */\n"
          + (f"      PHYS_UNIT \"{s.unit}\"\n" if s.unit else "")
          + "    /end CHARACTERISTIC\n")
    w(f"    /begin GROUP measurements \"the drive's state (segment 0)\" ROOT\n      /begin REF_MEASUREMENT\n"
      + "".join(f"        {s.name}\n" for s in meas) + "      /end REF_MEASUREMENT\n    /end GROUP\n")
    if chars:
        w(f"    /begin GROUP calibration \"the calibration page (segment 1), limits proven by the plan\" ROOT\n"
          f"      /begin REF_CHARACTERISTIC\n" + "".join(f"        {s.name}\n" for s in chars)
          + "      /end REF_CHARACTERISTIC\n    /end GROUP\n")
    w("  /end MODULE\n/end PROJECT\n")
    return "".join(L)


def _c_bytes(data: bytes, indent: str = "    ", per_line: int = 16) -> str:
    rows = []
    for i in range(0, len(data), per_line):
        rows.append(indent + ", ".join(f"0x{x:02X}" for x in data[i:i + per_line]) + ",")
    return "\n".join(rows)


def xcp_files(fw, files: dict[str, tuple[str, str]]) -> dict[str, tuple[str, str]]:
    """``NAME.a2l`` and the identification ROM ``annfw_xcp_rom.c``/``.h`` of a board's firmware."""
    b = fw.board
    a2l_name = f"{re.sub(r'[^A-Za-z0-9_.-]', '_', b.name)}.a2l"
    d = _drive_of(files)
    meas = measurements(fw, d)
    chars = characteristics(fw, d)
    text = render_a2l(fw, d, a2l_name, meas, chars)
    model_sha = getattr(b.controller.model, "sha256", None) if b.controller.model is not None else None
    key = epk(b.sha256, model_sha)
    name_b = b.name.encode("ascii", "replace")[:ROM_NAME_LEN - 1]
    a2l_b = a2l_name.encode("ascii", "replace")[:ROM_A2LNAME_LEN - 1]
    body = text.encode("ascii", "replace")
    rom = (key.encode().ljust(ROM_EPK_LEN, b"\0") + name_b.ljust(ROM_NAME_LEN, b"\0")
           + a2l_b.ljust(ROM_A2LNAME_LEN, b"\0") + body)
    assert len(rom) == ROM_A2L_OFF + len(body)
    hdr = (f"/* annfw_xcp_rom.h - the XCP identification ROM of board \"{b.name}\" (segment 2, read-only),\n"
           f" * generated by annfw {__version__}.  Do not edit: regenerate with annfw generate --board.  docs/xcp.md.\n"
           f" * GET_ID 5 (EPK), 0 (name), 1 (A2L file name) and 4 (the A2L text) set the MTA into it. */\n"
           f"#ifndef ANNFW_XCP_ROM_H\n#define ANNFW_XCP_ROM_H\n\n#include <stdint.h>\n\n"
           f"#define ANNFW_XCP_EPK \"{key}\"\n"
           f"#define ANNFW_XCP_ROM_EPK_OFF 0u\n#define ANNFW_XCP_ROM_EPK_LEN {len(key)}u\n"
           f"#define ANNFW_XCP_ROM_NAME_OFF {ROM_NAME_OFF}u\n#define ANNFW_XCP_ROM_NAME_LEN {len(name_b)}u\n"
           f"#define ANNFW_XCP_ROM_A2LNAME_OFF {ROM_A2LNAME_OFF}u\n#define ANNFW_XCP_ROM_A2LNAME_LEN {len(a2l_b)}u\n"
           f"#define ANNFW_XCP_ROM_A2L_OFF {ROM_A2L_OFF}u\n#define ANNFW_XCP_ROM_A2L_LEN {len(body)}u\n"
           f"#define ANNFW_XCP_ROM_SIZE {len(rom)}u\n"
           f"#define ANNFW_XCP_COMM_PRESCALER {comm_prescaler(b.commutation_hz) if b.commutation_hz else 1}u\n\n"
           f"extern const uint8_t annfw_xcp_rom[ANNFW_XCP_ROM_SIZE];\n\n#endif /* ANNFW_XCP_ROM_H */\n")
    checks = []
    for s in meas:
        checks.append(("annfw_drive_t", s))
    for s in chars:
        checks.append(("annfw_cal_t", s))
    chk = "\n".join(
        f"typedef char annfw_a2l_{s.name}[(offsetof({st}, {s.path}) == {s.address}u && "
        f"sizeof(((const {st} *)0)->{s.path}) == {c_layout._SCALARS[s.ctype]}u) ? 1 : -1];"
        for st, s in checks)
    src = (f"/* annfw_xcp_rom.c - the XCP identification ROM of board \"{b.name}\": EPK, name, A2L file name and\n"
           f" * the A2L text ({len(body)} bytes), generated by annfw {__version__}.  Do not edit.\n"
           f" * It also checks at compile time, on every target it is built for, that each address the A2L gives\n"
           f" * is the offsetof of its field (annfw.codegen.c_layout computed them before any ELF existed). */\n"
           f"#include <stddef.h>\n#include <stdint.h>\n\n#include \"annfw_drive.h\"\n#include \"annfw_xcp_rom.h\"\n\n"
           f"{chk}\n\n"
           f"const uint8_t annfw_xcp_rom[ANNFW_XCP_ROM_SIZE] = {{\n{_c_bytes(rom)}\n}};\n")
    return {a2l_name: ("a2l", text), "annfw_xcp_rom.h": ("header", hdr), "annfw_xcp_rom.c": ("source", src)}
