"""Struct layouts of the generated C headers, computed in Python for the two ABIs annfw builds for.

The A2L file gives every MEASUREMENT and CHARACTERISTIC a segment-relative address (``offsetof`` in
the drive's state or in the calibration page), so ``annfw generate`` must know the offsets before any
ELF exists.  This module reads the ``typedef struct``/``union`` declarations of the headers annfw
itself renders (fixed-width integer members, arrays, pointers, nested typedefs) and lays them out
with the C rules: each member at the next multiple of its alignment, the size rounded up to the
largest alignment.  Two ABIs: ``ilp32`` (Cortex-M, AAPCS: pointers 4 bytes, int64 aligned to 8) and
``lp64`` (the host, x86-64 and AArch64 System V: pointers 8 bytes).  An address the A2L uses must be
the same under both (:func:`field_offset` checks), and the generated ``annfw_xcp_rom.c`` checks every
one at compile time with ``offsetof``, so a layout this module got wrong cannot build.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ABIS = ("ilp32", "lp64")

_SCALARS = {
    "int8_t": 1, "uint8_t": 1, "char": 1, "signed char": 1, "unsigned char": 1,
    "int16_t": 2, "uint16_t": 2,
    "int32_t": 4, "uint32_t": 4,
    "int64_t": 8, "uint64_t": 8,
}
_QUALIFIERS = {"const", "volatile", "struct", "union", "static"}


class LayoutError(ValueError):
    """A declaration this module does not lay out (it only reads annfw's own headers)."""


@dataclass(frozen=True)
class Member:
    name: str
    ctype: str          # the base type name (a scalar, a typedef, or "*" for a pointer)
    dims: tuple[int, ...]
    offset: int
    size: int           # of one element
    align: int


@dataclass(frozen=True)
class Layout:
    name: str
    kind: str           # "struct" or "union"
    members: tuple[Member, ...]
    size: int
    align: int

    def member(self, name: str) -> Member:
        for m in self.members:
            if m.name == name:
                return m
        raise KeyError(name)


def _strip(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    text = re.sub(r"//[^\n]*", " ", text)
    return "\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("#"))


_TYPEDEF = re.compile(r"typedef\s+(struct|union)\s*\w*\s*\{(?P<body>[^{}]*)\}\s*(?P<name>\w+)\s*;", re.S)
_DECL = re.compile(r"^(?P<stars>[\s*]*(?:(?:const|volatile)\s*[\s*]*)*)(?P<name>\w+)(?P<dims>(?:\s*\[\s*\w+\s*\])*)\s*$")


_DEFINE = re.compile(r"^\s*#\s*define\s+(\w+)\s+\(?\s*(0[xX][0-9a-fA-F]+|\d+)[uUlL]*\s*\)?\s*(?:/[*/].*)?$", re.M)


def _defines(texts: tuple[str, ...]) -> dict[str, int]:
    """The integer ``#define``s of the headers (array sizes given by a macro, ``#define N 16u``)."""
    out: dict[str, int] = {}
    for t in texts:
        for m in _DEFINE.finditer(t):
            out.setdefault(m.group(1), int(m.group(2), 0))
    return out


def _dim(text: str, macros: dict[str, int], where: str) -> int:
    try:
        return int(text.rstrip("uUlL"), 0)
    except ValueError:
        if text in macros:
            return macros[text]
        raise LayoutError(f"{where}: the array size {text!r} is not an integer or an integer #define") from None


def parse_typedefs(*texts: str) -> dict[str, tuple[str, list[tuple[str, str, bool, tuple[int, ...]]]] | LayoutError]:
    """``{typedef name: (kind, [(member, base type, is_pointer, dims), ...])}`` of every struct/union
    typedef; a typedef this module cannot read maps to its :class:`LayoutError`, raised only when a
    layout needs it (the XCP slave's own headers, say, are not addressed by the A2L)."""
    macros = _defines(texts)
    out: dict[str, tuple[str, list[tuple[str, str, bool, tuple[int, ...]]]] | LayoutError] = {}
    for text in texts:
        for m in _TYPEDEF.finditer(_strip(text)):
            try:
                out[m.group("name")] = _members(m, macros)
            except LayoutError as exc:
                out[m.group("name")] = exc
    return out


def _members(m: re.Match, macros: dict[str, int]) -> tuple[str, list[tuple[str, str, bool, tuple[int, ...]]]]:
    """One typedef's members: (kind, [(member, base type, is_pointer, dims), ...])."""
    members = []
    for decl in m.group("body").split(";"):
        decl = " ".join(decl.split())
        if not decl:
            continue
        words = decl.replace("*", " * ").split()
        base = []
        i = 0
        while i < len(words) and words[i] != "*" and (words[i] in _QUALIFIERS or not base
                                                      or " ".join(base + [words[i]]) in _SCALARS):
            if words[i] not in _QUALIFIERS:
                base.append(words[i])
            i += 1
        btype = " ".join(base)
        rest = " ".join(words[i:])
        for d in rest.split(","):
            dm = _DECL.match(d.strip())
            if dm is None:
                raise LayoutError(f"typedef {m.group('name')}: cannot read the member {decl!r}")
            dims = tuple(_dim(x, macros, f"typedef {m.group('name')}")
                         for x in re.findall(r"\[\s*(\w+)\s*\]", dm.group("dims")))
            members.append((dm.group("name"), btype, "*" in dm.group("stars"), dims))
    return m.group(1), members


class Layouts(dict):
    """``{typedef name: Layout}``; ``errors`` holds why the others could not be laid out."""

    def __init__(self):
        super().__init__()
        self.errors: dict[str, LayoutError] = {}


def layouts(texts: list[str], abi: str) -> Layouts:
    """Every struct/union typedef of ``texts`` laid out for ``abi`` (``ilp32`` or ``lp64``)."""
    if abi not in ABIS:
        raise ValueError(f"abi: expected one of {ABIS}, got {abi!r}")
    ptr = 4 if abi == "ilp32" else 8
    decls = parse_typedefs(*texts)
    done: dict[str, Layout] = {}

    def size_align(t: str, stack: tuple[str, ...]) -> tuple[int, int]:
        if t in _SCALARS:
            return _SCALARS[t], _SCALARS[t]
        if t not in decls:
            raise LayoutError(f"unknown type {t!r} (in {' -> '.join(stack)})")
        lay = build(t, stack)
        return lay.size, lay.align

    def build(name: str, stack: tuple[str, ...] = ()) -> Layout:
        if name in done:
            return done[name]
        if name in stack:
            raise LayoutError(f"recursive type {name!r}")
        if isinstance(decls[name], LayoutError):
            raise decls[name]
        kind, decl = decls[name]
        off = 0
        align = 1
        members = []
        for mname, btype, is_ptr, dims in decl:
            sz, al = (ptr, ptr) if is_ptr else size_align(btype, stack + (name,))
            n = 1
            for d in dims:
                n *= d
            if kind == "struct":
                off = -(-off // al) * al
                members.append(Member(mname, "*" if is_ptr else btype, dims, off, sz, al))
                off += sz * n
            else:
                members.append(Member(mname, "*" if is_ptr else btype, dims, 0, sz, al))
                off = max(off, sz * n)
            align = max(align, al)
        size = -(-off // align) * align
        lay = Layout(name, kind, tuple(members), size, align)
        done[name] = lay
        return lay

    res = Layouts()
    for name in decls:
        try:
            res[name] = build(name)
        except LayoutError as exc:   # unreadable, or built on an unreadable one: absent, its error kept
            res.errors[name] = exc
    return res


def resolve(lays: dict[str, Layout], struct: str, path: str) -> tuple[int, str]:
    """(byte offset, scalar C type) of ``path`` (``a.b[3].c``) in ``struct``."""
    if struct not in lays:
        err = getattr(lays, "errors", {}).get(struct)
        raise LayoutError(f"{struct}: {err}" if err else f"no typedef {struct} in the rendered headers")
    off = 0
    cur = lays[struct]
    ctype = struct
    for part in path.split("."):
        m = re.fullmatch(r"(\w+)((?:\[\d+\])*)", part)
        if m is None:
            raise LayoutError(f"{struct}: cannot read the member path {path!r}")
        if cur is None:
            raise LayoutError(f"{struct}.{path}: {ctype} has no members")
        try:
            mem = cur.member(m.group(1))
        except KeyError:
            raise LayoutError(f"{struct}.{path}: {cur.name} has no member {m.group(1)!r}") from None
        idx = [int(x) for x in re.findall(r"\[(\d+)\]", m.group(2))]
        if len(idx) > len(mem.dims) or any(i >= d for i, d in zip(idx, mem.dims)):
            raise LayoutError(f"{struct}.{path}: index out of {mem.name}{list(mem.dims)}")
        stride = mem.size
        for d in mem.dims[len(idx):]:
            stride *= d
        elem = 0
        for k, i in enumerate(idx):
            inner = mem.size
            for d in mem.dims[k + 1:]:
                inner *= d
            elem += i * inner
        off += mem.offset + elem
        if len(idx) < len(mem.dims):
            raise LayoutError(f"{struct}.{path}: {mem.name} is an array; name one element")
        ctype = mem.ctype
        cur = lays.get(ctype)
    if ctype not in _SCALARS:
        raise LayoutError(f"{struct}.{path}: {ctype} is not a scalar")
    return off, ctype


def field_offset(texts: list[str], struct: str, path: str) -> tuple[int, str]:
    """(offset, C type) of ``struct.path``, the same under every ABI (else :class:`LayoutError`)."""
    res = {abi: resolve(layouts(texts, abi), struct, path) for abi in ABIS}
    if len(set(res.values())) != 1:
        raise LayoutError(f"{struct}.{path}: the offset differs between ABIs ({res}); an A2L address must be the "
                          f"same on the host and on Cortex-M: keep pointer members after every addressed field")
    return res[ABIS[0]]
