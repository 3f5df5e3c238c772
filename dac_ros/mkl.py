"""Which of MKL's float32 GEMM kernels this process runs (`DAC_MKL_DISPATCH`): MKL as shipped, or its kernels
for the CPU's instruction set.

torch's x86-64 wheels link Intel MKL, and MKL picks its GEMM kernels by CPU vendor before instruction set: on a CPU
that is not Intel's it runs its AVX2 kernels even where the CPU has AVX-512. On an AMD EPYC with AVX-512 a
256x256x256 float32 `torch.mm` on one thread ran at 87-91 GFLOP/s as shipped and 190-199 GFLOP/s with MKL told the
CPU is Intel's (its AVX-512 kernels), and `MKL_ENABLE_INSTRUCTIONS` changed nothing (it only lowers the ceiling).
MKL asks that question through one function, `mkl_serv_intel_cpu_true`, at the process's first GEMM, and keeps
the answer.

`DAC_MKL_DISPATCH`:
- `auto` (default): `isa` on an AMD CPU with AVX-512 (avx512f, bw, dq and vl, the set MKL's AVX-512 kernels
  need), where it was measured 1.3-2.1x the float32 update's throughput (benchmarks/README.md); `vendor`
  everywhere else. `import dac_ros` reads /proc/cpuinfo only (it does not import torch): the change is made right
  after torch's own import, or at once where torch is imported already. Where it cannot be made (a GEMM ran
  before, an MKL this module does not know), the process runs `vendor` and `fallback()` says why (the run's
  start-up line, `dac_ros.machine.mkl_hint`): never an error.
- `vendor`: MKL as shipped; the float32 results of the runs committed before `auto` was the default (their
  rows' machine column has no `| MKL isa`).
- `isa`: MKL's kernels chosen by the instruction set alone. `import dac_ros` points libtorch_cpu's call of
  `mkl_serv_intel_cpu_true` (its PLT slot) at six bytes that return 1 and count their calls, then runs one small
  GEMM and checks that MKL asked (so chose its kernels after the change). Where a GEMM ran before dac_ros was
  imported, MKL has chosen already: the slot is restored and RuntimeError says so, before any work. On an Intel
  CPU the answer is the one MKL gets anyway (no change, and no error: MKL's choice there is by instruction set
  either way); on a CPU without AVX-512, MKL's AVX2 kernels for Intel.
  The kernels differ from `vendor`'s, so results agree to float rounding, not bit for bit; within `isa`, runs
  repeat bit for bit. Every process of a lockstep run needs the same kernels (the variable is inherited by every
  node of a launch, and `auto` decides the same on one machine), as every run of a comparison does; result rows
  record the choice (`machine_record`).

`isa`: x86-64 Linux with torch's MKL only (ValueError naming the variable elsewhere). oneDNN's GEMMs (precision=bf16,
linear_backend=onednn*) do not go through MKL and are not affected.
"""

from __future__ import annotations

import ctypes
import importlib.abc
import importlib.util
import mmap
import os
import platform
import struct
import sys
from pathlib import Path
from typing import Any

ENV = "DAC_MKL_DISPATCH"
"""Environment variable naming MKL's kernel choice: auto (default), vendor or isa."""
CHOICES = ("auto", "vendor", "isa")
AVX512_SET = ("avx512f", "avx512bw", "avx512dq", "avx512vl")
"""The AVX-512 subsets MKL's AVX-512 (Skylake-server) kernels run on: auto picks isa on an AMD CPU with all four."""
SYMBOL = "mkl_serv_intel_cpu_true"
"""MKL's is-this-an-Intel-CPU function, called through libtorch_cpu's PLT when MKL picks its GEMM kernels."""
LIBRARY = "libtorch_cpu.so"

_state: dict[str, Any] = {"mode": "vendor"}
"""What this process runs: mode, and for isa the stub's mappings (kept alive), slot address and original pointer."""


def requested() -> str:
    """DAC_MKL_DISPATCH's value (auto where unset). ValueError naming the variable for any other value."""
    value = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if value not in CHOICES:
        raise ValueError(f"{ENV}={os.environ[ENV]!r}: expected one of {', '.join(CHOICES)}")
    return value


def mode() -> str:
    """The kernel choice in effect in this process: vendor or isa."""
    return str(_state["mode"])


def fallback() -> str:
    """auto on a CPU it picks isa for: why this process runs vendor instead ('' where it does not)."""
    return str(_state.get("fallback", ""))


def calls() -> int:
    """isa: how many times MKL has asked the stub (0 under vendor)."""
    counter = _state.get("counter")
    return 0 if counter is None else ctypes.c_uint64.from_buffer(counter).value


def _loaded(name: str) -> tuple[str, int]:
    """(path, load bias) of the loaded shared object whose file name is `name` (dl_iterate_phdr)."""

    class DlPhdrInfo(ctypes.Structure):
        _fields_ = [("addr", ctypes.c_void_p), ("name", ctypes.c_char_p)]

    found: list[tuple[str, int]] = []
    callback_type = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(DlPhdrInfo), ctypes.c_size_t, ctypes.c_void_p)

    def visit(info, size, data):
        path = (info.contents.name or b"").decode(errors="replace")
        if Path(path).name == name:
            found.append((path, info.contents.addr or 0))
            return 1
        return 0

    libc = ctypes.CDLL(None)
    libc.dl_iterate_phdr(callback_type(visit), None)
    if not found:
        raise ValueError(f"{ENV}={requested()}: {name} is not loaded in this process (torch's CPU library)")
    return found[0]


def plt_slot(path: str, symbol: str) -> int:
    """The offset (from the load bias) of the PLT slot through which the ELF shared object at `path` calls
    `symbol` (its R_X86_64_JUMP_SLOT relocation). KeyError where it has none."""
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
        if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
            raise ValueError(f"{path}: not a 64-bit little-endian ELF file")
        (phoff,) = struct.unpack_from("<Q", data, 0x20)
        phentsize, phnum = struct.unpack_from("<HH", data, 0x36)
        loads, dynamic = [], None
        for i in range(phnum):
            header = struct.unpack_from("<IIQQQQQQ", data, phoff + i * phentsize)
            p_type, p_offset, p_vaddr, p_filesz = header[0], header[2], header[3], header[5]
            if p_type == 1:  # PT_LOAD
                loads.append((p_vaddr, p_offset, p_filesz))
            elif p_type == 2:  # PT_DYNAMIC
                dynamic = (p_offset, p_filesz)
        if dynamic is None:
            raise ValueError(f"{path}: no dynamic section")

        def offset(vaddr: int) -> int:
            for start, off, size in loads:
                if start <= vaddr < start + size:
                    return vaddr - start + off
            raise ValueError(f"{path}: address {vaddr:#x} is in no loaded segment")

        tags: dict[int, int] = {}
        for j in range(dynamic[1] // 16):
            tag, value = struct.unpack_from("<qQ", data, dynamic[0] + 16 * j)
            if tag == 0:  # DT_NULL
                break
            tags.setdefault(tag, value)
        if 23 not in tags:  # DT_JMPREL
            raise KeyError(symbol)
        jmprel, size = offset(tags[23]), tags[2]  # DT_PLTRELSZ
        symtab, strtab = offset(tags[6]), offset(tags[5])  # DT_SYMTAB, DT_STRTAB
        wanted = symbol.encode()
        for k in range(size // 24):
            r_offset, r_info, _ = struct.unpack_from("<QQq", data, jmprel + 24 * k)
            if r_info & 0xFFFFFFFF != 7:  # R_X86_64_JUMP_SLOT
                continue
            (name_at,) = struct.unpack_from("<I", data, symtab + 24 * (r_info >> 32))
            start = strtab + name_at
            if data[start : start + len(wanted) + 1] == wanted + b"\0":
                return r_offset
    raise KeyError(symbol)


def _protection(address: int) -> int:
    """The PROT_* bits of the mapping holding `address` (/proc/self/maps)."""
    with open("/proc/self/maps") as f:
        for line in f:
            span, perms = line.split()[:2]
            lo, hi = (int(x, 16) for x in span.split("-"))
            if lo <= address < hi:
                return (
                    (mmap.PROT_READ if perms[0] == "r" else 0)
                    | (mmap.PROT_WRITE if perms[1] == "w" else 0)
                    | (mmap.PROT_EXEC if perms[2] == "x" else 0)
                )
    raise ValueError(f"address {address:#x} is not mapped")


def _write_pointer(slot: int, value: int) -> None:
    """Store `value` in the 8-byte slot at `slot`, lifting the page's write protection (RELRO) meanwhile."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.mprotect.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    page = slot & ~(mmap.PAGESIZE - 1)
    before = _protection(slot)
    if libc.mprotect(page, mmap.PAGESIZE, before | mmap.PROT_READ | mmap.PROT_WRITE) != 0:
        raise OSError(ctypes.get_errno(), f"{ENV}={requested()}: mprotect of {LIBRARY}'s PLT slot failed")
    ctypes.c_uint64.from_address(slot).value = value
    libc.mprotect(page, mmap.PAGESIZE, before)


def _stub() -> tuple[mmap.mmap, mmap.mmap, int]:
    """A function `int f(void)` that counts its calls in an 8-byte counter and returns 1: (code page, counter
    page, the function's address). The code page is written, then made read+execute (never writable and
    executable at once)."""
    counter = mmap.mmap(-1, mmap.PAGESIZE, prot=mmap.PROT_READ | mmap.PROT_WRITE)
    where = ctypes.addressof(ctypes.c_char.from_buffer(counter))
    code = b"\x48\xb8" + struct.pack("<Q", where)  # movabs rax, &counter
    code += b"\xf0\x48\xff\x00"  # lock inc qword ptr [rax]
    code += b"\xb8\x01\x00\x00\x00\xc3"  # mov eax, 1; ret
    page = mmap.mmap(-1, mmap.PAGESIZE, prot=mmap.PROT_READ | mmap.PROT_WRITE)
    page.write(code)
    address = ctypes.addressof(ctypes.c_char.from_buffer(page))
    libc = ctypes.CDLL(None, use_errno=True)
    libc.mprotect.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    if libc.mprotect(address, mmap.PAGESIZE, mmap.PROT_READ | mmap.PROT_EXEC) != 0:
        raise OSError(ctypes.get_errno(), f"{ENV}={requested()}: this system refuses executable memory (mprotect)")
    return page, counter, address


def _cpu_vendor_and_flags() -> tuple[str, frozenset[str]]:
    """(vendor_id, flags) of the first CPU in /proc/cpuinfo, read up to its first flags line (no torch; read here,
    not through dac_ros.machine, which imports this module); ("", {}) where there is none."""
    vendor, flags = "", frozenset[str]()
    try:
        with open("/proc/cpuinfo") as f:
            for ln in f:
                if ln.startswith("vendor_id"):
                    vendor = ln.split(":", 1)[1].strip()
                elif ln.startswith("flags"):
                    flags = frozenset(ln.split(":", 1)[1].split())
                    break
    except OSError:
        pass
    return vendor, flags


def intel_cpu() -> bool:
    """An Intel CPU (vendor_id GenuineIntel), where MKL as shipped already picks its kernels by instruction set, so
    isa holds whether or not MKL asked the stub after the change."""
    return _cpu_vendor_and_flags()[0] == "GenuineIntel"


def auto_isa_cpu() -> bool:
    """Whether auto picks isa here: x86-64 Linux and an AMD CPU (vendor_id AuthenticAMD) with AVX512_SET."""
    if platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        return False
    vendor, flags = _cpu_vendor_and_flags()
    return vendor == "AuthenticAMD" and set(AVX512_SET) <= flags


def _auto() -> None:
    """auto: isa now, or vendor with the reason kept (fallback())."""
    try:
        use_isa_kernels()
    except (ValueError, OSError, RuntimeError) as e:
        _state["fallback"] = str(e)


class _AfterTorch(importlib.abc.MetaPathFinder):
    """Runs _auto() right after torch's package has executed (its first import), before any code can use it."""

    def find_spec(self, fullname, path, target=None):
        if fullname != "torch":
            return None
        sys.meta_path.remove(self)  # once; the other finders find torch
        spec = importlib.util.find_spec(fullname)
        loader = spec.loader if spec is not None else None
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        run = loader.exec_module

        def exec_module(module):
            run(module)
            _auto()

        loader.exec_module = exec_module  # type: ignore[method-assign]  # this spec's loader only
        return spec


def use_isa_kernels() -> None:
    """Make MKL choose its GEMM kernels by instruction set (see the module docstring). Idempotent. ValueError
    where it cannot apply (not x86-64 Linux, torch without MKL); RuntimeError where MKL chose before this call."""
    if _state["mode"] == "isa":
        return
    if platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        raise ValueError(f"{ENV}={requested()} needs x86-64 Linux (this is {platform.system()} {platform.machine()})")
    import torch

    if not torch.backends.mkl.is_available():
        raise ValueError(f"{ENV}={requested()} needs torch built with MKL (this torch {torch.__version__} has none)")
    path, bias = _loaded(LIBRARY)
    try:
        slot = bias + plt_slot(path, SYMBOL)
    except KeyError:
        raise ValueError(f"{ENV}={requested()}: {path} calls no {SYMBOL} (an MKL this module does not know)") from None
    page, counter, address = _stub()
    original = ctypes.c_uint64.from_address(slot).value
    _write_pointer(slot, address)
    a = torch.ones(16, 16)
    torch.mm(a, a)  # MKL's first GEMM chooses its kernels (and asks the stub), a later one does not ask
    if ctypes.c_uint64.from_buffer(counter).value == 0 and not intel_cpu():
        _write_pointer(slot, original)
        page.close()
        raise RuntimeError(
            f"{ENV}={requested()}: MKL chose its kernels before dac_ros was imported (a float32 GEMM ran first in this "
            "process); import dac_ros before anything that multiplies matrices"
            + (", or unset the variable" if requested() == "isa" else "")
        )
    _state.update(mode="isa", page=page, counter=counter, slot=slot, original=original)


def apply_environment() -> str:
    """Apply DAC_MKL_DISPATCH (imported with dac_ros); returns the mode in effect. vendor, and auto where it picks
    vendor, touch nothing (and import nothing); auto where it picks isa acts once torch is imported."""
    want = requested()
    if want == "isa":
        use_isa_kernels()
    elif want == "auto" and auto_isa_cpu() and _state["mode"] == "vendor" and "fallback" not in _state:
        if "torch" in sys.modules:
            _auto()
        elif not any(isinstance(f, _AfterTorch) for f in sys.meta_path):
            sys.meta_path.insert(0, _AfterTorch())
    return mode()
