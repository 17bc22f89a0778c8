"""The width at which Taichi's LLVM vectorises on this CPU (docs/portability.md: "The vector
width on CPUs that LLVM 15 does not know").

Taichi 1.7 optimises every CPU kernel for the CPU that its LLVM (15) names, with no features
of its own (`llvm::sys::getHostCPUName()` and an empty feature string). On a CPU newer than
LLVM 15, such as AMD's Zen 5 (family 1Ah), that name is "generic", so the optimiser's cost
model knows only SSE2 and vectorises every loop 4 floats wide, although the machine code is
then emitted for the whole CPU (AVX-512 included): the lanes kernel ran at half its speed.

`init` therefore sets LLVM's own loop-vectoriser option `-force-vector-width` on such a CPU
(LLVM says "generic" and /proc/cpuinfo lists avx2), the option that `#pragma clang loop
vectorize_width` sets per loop: 8 floats (one AVX2 register) for every kernel; where the CPU
has AVX-512, the lanes kernel pads its lanes to a multiple of 16 (`lane_multiple`) and compiles
16 floats wide (`lane_width`; the option is set again around that kernel's launch,
`for_lanes`, so each variant always compiles at its own width). The width changes no result:
with `-hints-allow-reordering=0` and fast-math off, LLVM neither reorders a float sum nor fuses
a multiply-add, so each lane computes the same IEEE operations at any width (the golden hashes
are the same either way). Taichi's offline cache keeps the optimised code but not LLVM's
options in its key, so forced widths get a cache folder of their own (`cache_subfolder`).

Taichi exports no LLVM function, but its library keeps its symbol table: LLVM's C function
`LLVMParseCommandLineOptions` and `llvm::sys::getHostCPUName` are found there by name and
called through ctypes. Where anything of that is missing (another platform, a stripped build,
a CPU without AVX2), nothing is forced and Taichi's own choice stands.

TAICHI_SWARM_VECTOR_WIDTH (or `init(vector_width=...)`) overrides the choice: "auto" (the rule
above), "off" (Taichi's own), or 4, 8 or 16.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import mmap
import os
import platform
import re
import struct
import sys
import tempfile
from pathlib import Path

import numpy as np

from .config import fail, is_int

ENV = "TAICHI_SWARM_VECTOR_WIDTH"
WIDTHS = (4, 8, 16)  # floats per vector: SSE, AVX2, AVX-512
AUTO_WIDTH = 8  # the lanes kernel's least padding multiple, and the tiles' lanes
# what LLVM prints for each loop it cannot vectorise at a forced width
REMARK = re.compile(rb"^remark: .*loop not vectorized")
_SYMBOLS = (b"LLVMParseCommandLineOptions", b"_ZN4llvm3sys14getHostCPUNameEv",
            b"PyInit_taichi_python")  # fmt: skip
_state: dict = {}


def setting(value: int | str | None = None) -> int | str:
    """The width asked for: `value`, else $TAICHI_SWARM_VECTOR_WIDTH, else "auto"; "auto",
    "off" or one of WIDTHS (a field error otherwise)."""
    name = "vector_width"
    if value is None:
        value = os.environ.get(ENV, "auto")
        name = ENV
    if isinstance(value, str) and value.strip().isdigit():
        value = int(value)
    if value in ("auto", "off") or (is_int(value) and value in WIDTHS):
        return value
    fail(name, f"auto, off or one of {', '.join(map(str, WIDTHS))}", value)


def auto_width(llvm_cpu: str | None, flags: set[str]) -> int | None:
    """The widest width "auto" forces: where LLVM does not know the CPU ("generic") and the CPU
    has AVX2, 16 with AVX-512 (avx512f), else 8; None where LLVM knows the CPU (its cost model
    knows the CPU's vectors) or the CPU has no AVX2."""
    if llvm_cpu != "generic" or "avx2" not in flags:
        return None
    return 16 if "avx512f" in flags else 8


def lane_width(widest: int, nc: int) -> int:
    """The width for the lanes kernel's loops of nc lanes: the widest of WIDTHS up to `widest`
    that divides nc (a wider one would leave the loop's last lanes to scalar code)."""
    return max(w for w in WIDTHS if w <= widest and nc % w == 0)


def lane_multiple() -> int:
    """What the lanes kernel pads its lanes to (`kernels_lanes.lanes`): 16 where the widest
    forced width is 16, so that every lane loop compiles 16 floats wide, else AUTO_WIDTH. On the
    Zen 5 machine, padded to 16 at width 16, N = 5, 20 and 50 cost 10-20 % less per
    robot-substep than padded to 8 (docs/results/performance, the eighth step)."""
    return 16 if (_state.get("widest") or 0) >= 16 else AUTO_WIDTH


def default_width(widest: int) -> int:
    """The width for every other kernel: at most AUTO_WIDTH (the tiles' 8 lanes, and loops
    whose trip count is not a multiple of 16)."""
    return min(widest, AUTO_WIDTH)


def cpu_flags() -> set[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    line = next((x for x in text.splitlines() if x.startswith("flags")), "")
    return set(line.partition(":")[2].split())


def _library() -> Path | None:
    """Taichi's compiled library (the one that holds its LLVM)."""
    from taichi._lib import core  # the compiled module itself

    path = getattr(core, "__file__", None)
    return Path(path) if path and path.endswith(".so") else None


@functools.cache
def _addresses() -> dict[bytes, int] | None:
    """The run-time addresses of _SYMBOLS in Taichi's library, from its ELF symbol table (the
    library's load address from its one exported name); None where any is missing."""
    if sys.platform != "linux" or platform.machine() != "x86_64":
        return None
    path = _library()
    try:
        with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
            values = _symbol_values(m, _SYMBOLS)
    except (OSError, ValueError, TypeError, IndexError, BufferError, struct.error):
        return None
    if values is None:
        return None
    lib = ctypes.CDLL(str(path))
    base = ctypes.cast(lib.PyInit_taichi_python, ctypes.c_void_p).value - values[_SYMBOLS[-1]]
    return {name: base + value for name, value in values.items()}


def _symbol_values(m, names: tuple[bytes, ...]) -> dict[bytes, int] | None:
    """Each named function's value in an ELF64 file's .symtab; None if one is absent."""
    if m[:5] != b"\x7fELF\x02":
        return None
    (shoff,) = struct.unpack_from("<Q", m, 0x28)
    (shnum,) = struct.unpack_from("<H", m, 0x3C)
    section = np.dtype([("name", "<u4"), ("type", "<u4"), ("flags", "<u8"), ("addr", "<u8"),
                        ("offset", "<u8"), ("size", "<u8"), ("link", "<u4"), ("info", "<u4"),
                        ("align", "<u8"), ("entsize", "<u8")])  # fmt: skip
    sections = np.frombuffer(m, dtype=section, count=shnum, offset=shoff).copy()
    tables = sections[sections["type"] == 2]  # SHT_SYMTAB
    if len(tables) != 1:
        return None  # stripped
    table = tables[0]
    strings = sections[int(table["link"])]
    symbol = np.dtype([("name", "<u4"), ("info", "u1"), ("other", "u1"), ("shndx", "<u2"),
                       ("value", "<u8"), ("size", "<u8")])  # fmt: skip
    # copies (8 MB for Taichi's), so that no view of the mapped file outlives it
    symbols = np.frombuffer(m, dtype=symbol, count=int(table["size"]) // 24,
                            offset=int(table["offset"])).copy()  # fmt: skip
    lo, size = int(strings["offset"]), int(strings["size"])
    out = {}
    for name in names:
        at = m.find(b"\0" + name + b"\0", lo, lo + size)
        if at < 0:
            return None
        hit = symbols[(symbols["name"] == at + 1 - lo) & (symbols["info"] & 0xF == 2)]  # FUNC
        if len(hit) == 0:
            return None
        out[name] = int(hit["value"][0])
    return out


class _StringRef(ctypes.Structure):
    _fields_ = [("data", ctypes.c_char_p), ("size", ctypes.c_size_t)]


def llvm_host_cpu() -> str | None:
    """The CPU name Taichi's optimiser asks LLVM for (`llvm::sys::getHostCPUName`), None where
    it cannot be read."""
    at = _addresses()
    if at is None:
        return None
    name = ctypes.CFUNCTYPE(_StringRef)(at[_SYMBOLS[1]])()
    return ctypes.string_at(name.data, name.size).decode()


def force(width: int) -> bool:
    """Set LLVM's `-force-vector-width=width` in this process (it holds for every kernel
    compiled from then on); True if it was set."""
    at = _addresses()
    if at is None:
        return False
    parse = ctypes.CFUNCTYPE(None, ctypes.c_int, ctypes.POINTER(ctypes.c_char_p), ctypes.c_char_p)
    # a forced width also lets LLVM reorder a float sum it vectorises (as a pragma would),
    # unless hints-allow-reordering is off: off, every lane's sums keep their order
    args = [b"taichi_swarm", f"-force-vector-width={width}".encode(), b"-hints-allow-reordering=0"]
    parse(at[_SYMBOLS[0]])(len(args), (ctypes.c_char_p * len(args))(*args), b"")
    _state["current"] = width
    return True


def choose(value: int | str | None = None) -> dict:
    """Apply the width asked for (`setting`) in this process, before Taichi compiles anything:
    {"vector_width": the widest forced width or 0 (Taichi's own), "llvm_cpu": LLVM's name for
    the CPU or ""}. "auto" and "off" leave the width to Taichi where `auto_width` says None."""
    asked = setting(value)
    cpu = llvm_host_cpu()
    widest = auto_width(cpu, cpu_flags()) if asked == "auto" else None if asked == "off" else asked
    if widest is not None and not force(default_width(widest)):
        widest = None
    _state["widest"] = widest
    if widest is not None:
        quiet_first_compiles()
    return {"vector_width": widest or 0, "llvm_cpu": cpu or ""}


def cache_subfolder(widest: int) -> str:
    """The offline cache's folder for code vectorised at forced widths up to `widest` (under
    Taichi's own): the widths follow from `widest` alone, so its code is always the same."""
    return f"llvm-vector-width-{widest}"


@contextlib.contextmanager
def for_lanes(nc: int):
    """Kernels compiled in this block (the lanes kernel of nc lanes) at `lane_width`; the
    default width again after it. A no-op where no width is forced."""
    widest = _state.get("widest")
    if widest is None or lane_width(widest, nc) == _state["current"]:
        yield
        return
    force(lane_width(widest, nc))
    try:
        yield
    finally:
        force(default_width(widest))


@contextlib.contextmanager
def without_remarks():
    """Leave out of the process's stderr (file descriptor 2) the lines REMARK matches that are
    written meanwhile; every other line comes out as written, when the block ends. LLVM prints
    one such remark for each loop it cannot vectorise at a forced width, as it compiles."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield
        return
    try:
        tmp = tempfile.TemporaryFile()
    except OSError:  # no temporary folder: the remarks show, nothing else changes
        os.close(saved)
        yield
        return
    os.dup2(tmp.fileno(), 2)
    try:
        yield
    finally:
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        tmp.seek(0)
        kept = b"".join(x for x in tmp.read().splitlines(keepends=True) if not REMARK.match(x))
        tmp.close()
        if kept:
            os.write(2, kept)


def quiet_first_compiles() -> None:
    """Run each kernel variant's first launch (where Taichi compiles it, or loads it from the
    offline cache) `without_remarks`; later launches run as they are."""
    from taichi.lang import kernel_impl

    launch = kernel_impl.Kernel.launch_kernel
    if getattr(launch, "_without_remarks", False):
        return
    seen: set[int] = set()

    @functools.wraps(launch)
    def first_quiet(self, t_kernel, *args):
        if id(t_kernel) in seen:
            return launch(self, t_kernel, *args)
        seen.add(id(t_kernel))
        with without_remarks():
            return launch(self, t_kernel, *args)

    first_quiet._without_remarks = True
    kernel_impl.Kernel.launch_kernel = first_quiet
