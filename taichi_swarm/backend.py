"""Taichi start-up: `init` once per process, and which backend really ran (docs/api.md).

An explicitly requested GPU backend never falls back to the CPU silently: if it cannot start,
`init` raises. `backend_info()` is what every log records.

Taichi's fast-math is off by default (`fast_math=False`): with it on, LLVM may reassociate sums
and fuse multiply-adds, and it chooses differently for each CPU (AVX2 or AVX-512) and for each
variant of a kernel, so one result could differ by an ulp from machine to machine. Off, it
measured as fast (docs/portability.md: what is guaranteed, and the cost).
"""

from __future__ import annotations

import contextlib
import functools
import os
import platform
import subprocess
import sys
import textwrap
import time
import warnings
import weakref
from pathlib import Path

from .config import check_bool, check_choice, fail, is_int
from .vector_width import cache_subfolder
from .vector_width import choose as choose_vector_width
from .vector_width import setting as vector_width_setting

ARCHES = ("cpu", "cuda", "vulkan", "metal", "gpu")
STALE_LOCK_S = 60.0  # an older lock of Taichi's offline cache is a killed process's leftover
GPU_ARCHES = ("cuda", "vulkan", "metal")  # what "gpu" tries, in this order
# The offline cache's size limit. Taichi's own, 100 MB, holds about 200 of our kernel variants
# (0.4-0.6 MB each: the lanes are unrolled); past it every process's exit deletes the least
# recently used quarter, so a study of many models (or the test suite) compiled the same
# variants again and again (docs/results/performance: the offline cache's limit).
CACHE_LIMIT_BYTES = 1 << 30  # Taichi keeps it in a 32-bit int
_state: dict = {}


def init(arch: str = "cpu", cpu_threads: int | None = None, fast_math: bool = False,
         vector_width: int | str | None = None, **options) -> dict:  # fmt: skip
    """Start Taichi on `arch` ("cpu", "cuda", "vulkan", "metal" or "gpu" = any GPU).

    fast_math: Taichi's fast-math (off by default, so that results do not depend on the CPU;
    a run made with it on resumes only with it on). options: more `ti.init` settings, over
    ours (Taichi's CFG optimisation is off here: same bits, 3-7x faster compiles; its
    frontend remembers what it computes again and again, `quicker_taichi_frontend`; and its
    offline cache may hold CACHE_LIMIT_BYTES = 1 GiB of compiled kernels). vector_width (CPU
    only): "auto" (the default, else $TAICHI_SWARM_VECTOR_WIDTH), "off", 4, 8 or 16, the width
    LLVM vectorises at where it does not know the CPU (`vector_width`). Call once
    per process; a second call with the same arguments is a no-op, with different ones an
    error (Taichi's state is per process). Returns `backend_info()`.
    """
    check_choice("arch", arch, ARCHES)
    if cpu_threads is not None and not (is_int(cpu_threads) and cpu_threads >= 1):
        fail("cpu_threads", "a positive integer or None", cpu_threads)
    check_bool("fast_math", fast_math)
    asked = vector_width_setting(vector_width)
    request = (arch, cpu_threads, bool(fast_math), asked, tuple(sorted(options.items())))
    if _state.get("ended"):
        raise RuntimeError("taichi_swarm.init: Taichi was shut down in this process (`shutdown`)")
    if _state:
        if _state["request"] == request:
            return backend_info()
        raise RuntimeError(
            f"taichi_swarm.init: already initialised with {_state['request'][:3]}; Taichi allows "
            "one backend per process (start a new process for another)"
        )
    import taichi as ti

    quicker_taichi_frontend()
    if arch == "gpu":
        arch = _first_gpu()
    vectors = {"vector_width": 0, "llvm_cpu": ""}
    if arch == "cpu":  # before Taichi compiles anything; a forced width has a cache of its own
        vectors = choose_vector_width(asked)
        if vectors["vector_width"]:
            base = cache_dir(options.get("offline_cache_file_path"))
            sub = base / cache_subfolder(vectors["vector_width"])
            options["offline_cache_file_path"] = str(sub)
    clear_stale_cache_lock(options.get("offline_cache_file_path"))  # of the folder used
    kwargs = dict(
        arch=getattr(ti, arch),
        default_fp=ti.f32,
        default_ip=ti.i32,
        enable_fallback=False,  # never report CPU numbers as GPU ones
        log_level=ti.ERROR,  # Taichi's own probe warnings; our error line says it all
        unrolling_limit=0,  # the 9 x 9 reservoir is unrolled on purpose (81 statements)
        # Taichi's own store-to-load forwarding took 3/4 of a lanes kernel's compile (its
        # reaching-definition analysis over the unrolled lanes); LLVM's passes do the same work
        # after it, so off the kernels compile 3x faster, run as fast and give the same bits
        # (docs/results/performance: compile time).
        cfg_optimization=False,
        fast_math=bool(fast_math),
        offline_cache_max_size_of_files=CACHE_LIMIT_BYTES,
    )
    if cpu_threads is not None:
        kwargs["cpu_max_num_threads"] = cpu_threads
    kwargs.update(options)
    try:
        ti.init(**kwargs)
    except Exception as exc:  # Taichi raises RuntimeError or its own types
        raise RuntimeError(f"arch: backend {arch!r} could not start ({exc})") from None
    ti.set_logging_level(ti.WARN)
    actual = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
    _state.update(request=request, arch=actual, cpu_threads=cpu_threads,
                  fast_math=bool(fast_math), **vectors)  # fmt: skip
    return backend_info()


@functools.cache
def available(arch: str) -> bool:
    """Whether Taichi starts on `arch` with no fallback, probed once per process in a child
    process (a backend's failed start-up can crash the process that tries it)."""
    probe = f"import taichi as ti; ti.init(arch=ti.{arch}, enable_fallback=False)"
    try:
        return subprocess.run([sys.executable, "-c", probe], capture_output=True,
                              timeout=120).returncode == 0  # fmt: skip
    except subprocess.TimeoutExpired:
        return False


def in_fresh_process(fn, *args, timeout: float = 1800, died: str = "the subprocess died"):
    """fn(*args) in a fresh `spawn` process (never fork one that runs Taichi: ti.init is per
    process); RuntimeError(died) if that process dies. fn must be importable (top level)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")
    try:
        with ProcessPoolExecutor(1, mp_context=ctx) as pool:
            return pool.submit(_then_shutdown, fn, *args).result(timeout=timeout)
    except BrokenProcessPool:
        raise RuntimeError(died) from None


def _then_shutdown(fn, *args):
    """fn(*args), then Taichi ended (`shutdown`): the fresh process's last task."""
    try:
        return fn(*args)
    finally:
        shutdown()


def _first_gpu() -> str:
    """The first of cuda, vulkan, metal that starts (`available`): Taichi's own "gpu" choice
    also tries OpenGL, whose start-up can crash the whole process."""
    for arch in GPU_ARCHES:
        if available(arch):
            return arch
    raise RuntimeError(f"arch: backend 'gpu' could not start (none of {', '.join(GPU_ARCHES)} "
                       "is available)")  # fmt: skip


@functools.lru_cache(maxsize=1 << 16)
def _wrapped(width: int, text: str) -> tuple[str, ...]:
    return tuple(textwrap.TextWrapper(width=width).wrap(text))


class RememberingWrapper(textwrap.TextWrapper):
    """`textwrap.TextWrapper` that, made with a width alone (as Taichi makes it), remembers
    what it wrapped: the same lines as TextWrapper's, each computed once per process."""

    def __init__(self, width: int = 70, **settings):
        super().__init__(width=width, **settings)
        self._plain = not settings  # other settings wrap as TextWrapper does, every time

    def wrap(self, text: str) -> list[str]:
        return list(_wrapped(self.width, text)) if self._plain else super().wrap(text)


def remembering_source(getter):
    """`getter` (Taichi's `getsourcelines` or `getsourcefile`) remembered per function object:
    the frontend asks again each time it inlines a `ti.func` (about 40 times per kernel
    variant), and inspect tokenizes the function's file to answer. The lines come back as a
    fresh list, so a caller's changes stay its own."""
    memo: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    @functools.wraps(getter)
    def remembered(obj):
        try:
            got = memo[obj]
        except (KeyError, TypeError):  # TypeError: not weakly referable (asked each time)
            got = getter(obj)
            if isinstance(got, tuple):
                got = (tuple(got[0]), got[1])
            with contextlib.suppress(TypeError):
                memo[obj] = got
        return (list(got[0]), got[1]) if isinstance(got, tuple) else got

    return remembered


_BLOCKS = ("For", "While", "FunctionDef", "If")  # nodes whose text ends before their body


def remembering_pos_info(pos_info):
    """Taichi's `ASTTransformerContext.get_pos_info(node)` remembered by everything its text
    reads: the file, the line offset and the function's name (its first line), the indent, the
    node's positions and the source lines they span. The frontend writes that text for every
    name and statement, again for each copy of an unrolled loop, so the same keys come back
    thousands of times per kernel variant."""
    memo: dict = {}

    @functools.wraps(pos_info)
    def remembered(self, node):
        try:
            lo, end = node.lineno, node.end_lineno
            hi = max(node.body[0].lineno - 1, lo) if type(node).__name__ in _BLOCKS else end
            lines = tuple(self.src[lo - 1 : max(hi, lo)])
            key = (self.file, self.lineno_offset, self.func.func.__name__, self.indent, lo, end,
                   node.col_offset, node.end_col_offset, lines)  # fmt: skip
            text = memo.get(key)
        except Exception:  # a node or context unlike the parser's: Taichi's own, every time
            return pos_info(self, node)
        if text is None:
            if len(memo) >= 1 << 17:
                memo.clear()
            memo[key] = text = pos_info(self, node)
        return text

    return remembered


def quicker_taichi_frontend() -> bool:
    """Make Taichi 1.7's kernel frontend remember what it computes again and again; True if
    this call did. Every kernel variant a process uses starts with the frontend's walk over the
    kernel's Python syntax tree, even when the compiled code then comes from the offline cache.
    For every name and statement it writes the text a compile error would show (the source
    line and a ^ hint under it, wrapped by textwrap at 80 columns), and for each inlined
    `ti.func` it asks inspect for the function's source. In the lanes kernel's unrolled loops
    the same lines and functions come back thousands of times (docs/results/performance: a
    kernel variant's start). Each answer is now computed once per process: the same text, so
    error messages and compiled kernels are unchanged. `init` calls this."""
    from taichi.lang import kernel_impl
    from taichi.lang.ast import ast_transformer_utils

    if ast_transformer_utils.TextWrapper is RememberingWrapper:
        return False
    ast_transformer_utils.TextWrapper = RememberingWrapper
    kernel_impl.getsourcelines = remembering_source(kernel_impl.getsourcelines)
    kernel_impl.getsourcefile = remembering_source(kernel_impl.getsourcefile)
    context = ast_transformer_utils.ASTTransformerContext
    context.get_pos_info = remembering_pos_info(context.get_pos_info)
    return True


def cache_dir(path: str | None = None) -> Path:
    """The folder of Taichi's offline cache (the compiled kernels): `path`, else
    $TI_OFFLINE_CACHE_FILE_PATH, else Taichi's default (~/.cache/taichi/ticache)."""
    if path is None:
        path = os.environ.get("TI_OFFLINE_CACHE_FILE_PATH")
    if path is None:
        import taichi as ti

        path = ti.lang.impl.default_cfg().offline_cache_file_path
    return Path(path).expanduser()


def clear_stale_cache_lock(path: str | None = None) -> bool:
    """Remove the lock file of Taichi's offline cache if it is older than STALE_LOCK_S; True if
    it did. Taichi holds that lock while it reads or writes the cache's index (well under a
    second) and waits about 0.2 s for it. A process killed meanwhile (SIGKILL, a job's time
    limit) leaves the file behind, and from then on every process ignores the whole cache and
    compiles each kernel anew, with a warning only (docs/reliability.md). `init` calls this."""
    lock = cache_dir(path) / "ticache.lock"
    try:
        age = time.time() - lock.stat().st_mtime
    except OSError:  # no lock: the usual case
        return False
    if age <= STALE_LOCK_S:
        return False
    try:
        lock.unlink()
    except FileNotFoundError:  # another process removed it first
        return False
    except OSError as exc:  # not ours to remove: Taichi goes on without its cache, as before
        warnings.warn(f"Taichi's offline cache at {lock.parent} is locked by a leftover file "
                      f"that cannot be removed ({exc.strerror}); kernels compile anew",
                      stacklevel=2)  # fmt: skip
        return False
    return True  # silently: a command's stderr stays its own lines


def shutdown() -> None:
    """End Taichi in this process while Python still runs (`ti.reset`): the command line's last
    step. Left to the interpreter's exit, Taichi's program is freed by the garbage collector
    in the middle of tearing down the modules, in no fixed order with the objects that use it,
    and rarely that crashes the process (SIGSEGV) after its work and its exit status are done.
    A script of your own can end the same way. Nothing of Taichi can run here afterwards
    (`init` raises). A no-op before `init`."""
    if not _state or _state.get("ended"):
        return
    import taichi as ti

    ti.reset()
    _state["ended"] = True


def ensure_init(arch: str = "cpu", fast_math: bool | None = None) -> None:
    """Start `arch` if nobody called `init` yet (scripts that only call `evaluate`); if Taichi
    already runs, it must be on the arch asked for, and with the fast_math asked for (None:
    whatever runs, else the default)."""
    if not _state or _state.get("ended"):
        init(arch, fast_math=bool(fast_math))  # after `shutdown`: its error
    elif _state["request"][0] != arch:
        raise RuntimeError(
            f"arch: Taichi already runs on {_state['request'][0]!r} in this process, not {arch!r}"
        )
    elif fast_math is not None and _state["fast_math"] != bool(fast_math):
        raise RuntimeError(
            f"fast_math: Taichi already runs with fast_math = {_state['fast_math']} in this "
            f"process, not {bool(fast_math)} (start a new process for the other setting)"
        )


def fast_math() -> bool | None:
    """Whether the running Taichi has fast-math on; None before `init`."""
    return _state.get("fast_math")


def arch() -> str | None:
    """The arch that actually runs ("x64", "cuda", ...), None before `init`; unlike
    `backend_info` it asks the device nothing."""
    return _state.get("arch")


def backend_info() -> dict:
    """The backend that actually runs: arch, device, thread cap and versions, for logs."""
    import taichi as ti

    if not _state:
        return {"arch": None}
    device = platform.processor() or platform.machine()
    if _state["arch"] == "cuda":
        try:
            import subprocess

            device = subprocess.run(
                ["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                capture_output=True, text=True, timeout=10, check=False,
            ).stdout.strip().splitlines()[0]  # fmt: skip
        except Exception:
            device = "cuda device"
    return {
        "arch": _state["arch"],
        "device": device,
        "cpu_threads": _state["cpu_threads"] or os.cpu_count(),
        "fast_math": _state["fast_math"],
        "vector_width": _state["vector_width"],  # forced by `vector_width`, 0: Taichi's own
        "llvm_cpu": _state["llvm_cpu"],
        "taichi_version": ".".join(map(str, ti.__version__)),
    }
