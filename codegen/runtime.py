"""Compiling for the simulator: CasADi ``Function`` -> generated C -> cached shared library.

:func:`compile_function` generates C code for a :class:`casadi.Function` with
:class:`casadi.CodeGenerator`, appends a tiny wrapper that owns static work buffers, builds
it with a C compiler into a shared library cached by a content hash, and loads it with
:mod:`ctypes`.  The resulting :class:`CompiledFunction` is called with one zero-argument
ctypes call per evaluation, so the per-call overhead is a few microseconds instead of the
tens of microseconds of a plain CasADi call from Python.

If no compiler is available or the build fails, a :class:`RuntimeWarning` is emitted and a
:class:`VirtualMachineFunction` with the identical interface (backed by CasADi's own
evaluator) is returned instead.

Notes
-----
The flat input (output) buffer holds the nonzeros of all inputs (outputs) concatenated, in
CasADi's column-major nonzero order.  The buffers live in the shared library itself, so all
objects backed by the same library file share them: results of ``call_flat`` are
overwritten by the next call of any of them, and the objects are not thread-safe.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

import casadi
import numpy as np

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

from .files import atomic_write_text, publish, sha256_of
from .options import code_generator, render_template

__all__ = [
    "LIB_SUFFIX",
    "CompiledFunction",
    "VirtualMachineFunction",
    "build_library",
    "build_lock",
    "cached_entry_intact",
    "cached_or_built",
    "compile_function",
    "default_cache_dir",
    "find_compiler",
    "library_path",
    "to_numpy_output",
]

_BASENAME = "rotorftc_gen"  # prefix of CasADi's internal symbols in the generated source
#: File suffix of the shared libraries this platform loads.
LIB_SUFFIX = ".dll" if os.name == "nt" else ".so"


def default_cache_dir() -> Path:
    """Return the default library cache directory.

    Returns
    -------
    pathlib.Path
        ``$ROTORFTC_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/rotorftc``, else
        ``~/.cache/rotorftc``.
    """
    env = os.environ.get("ROTORFTC_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "rotorftc"


def _output_shape(sp: casadi.Sparsity) -> tuple[int, ...]:
    """Shape rule shared by all outputs: ``n x 1`` -> ``(n,)``, else ``(rows, cols)``."""
    return (sp.size1(),) if sp.size2() == 1 else (sp.size1(), sp.size2())


def to_numpy_output(value: casadi.DM | np.ndarray, sparsity: casadi.Sparsity) -> np.ndarray:
    """Convert an output value to a new dense numpy array using the output shape rule.

    Parameters
    ----------
    value : casadi.DM or array_like
        Either a DM with pattern ``sparsity`` or the 1-D vector of its nonzeros
        (column-major nonzero order).
    sparsity : casadi.Sparsity
        Sparsity pattern of the output.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` for an ``n x 1`` column (so ``(1,)`` for a scalar), otherwise the dense
        ``(rows, cols)`` matrix.  Structural zeros are filled with ``0.0``.
    """
    if isinstance(value, casadi.DM):
        value = casadi.project(value, sparsity).nonzeros()
    return _OutputSpec(sparsity, 0).extract(np.asarray(value, dtype=float).reshape(-1))


class _InputSpec:
    """Where one input lives in the flat input buffer and which values it accepts."""

    __slots__ = ("idx", "name", "numel", "nz", "shape", "views")

    def __init__(self, name: str, sp: casadi.Sparsity, start: int, buf: np.ndarray) -> None:
        self.name = name
        rows, cols = self.shape = (sp.size1(), sp.size2())
        self.numel = sp.numel()
        self.nz = buf[start : start + sp.nnz()]
        shapes = {self.shape}
        if rows == 1 or cols == 1 or self.numel == 0:  # vectors: also flat or transposed
            shapes |= {(self.numel,), (cols, rows)} | ({()} if self.numel == 1 else set())
        # Accepted value shape -> column-major view of the buffer with that shape: one dict
        # lookup validates the value and picks a view it can be copied into directly.
        # Sparse inputs have no views and always take the general path in `write`.
        dense = sp.is_dense()
        self.views = {s: self.nz.reshape(s, order="F") for s in shapes} if dense else {}
        self.idx = None if dense else np.asarray(sp.find(), dtype=np.intp)

    def write(self, index: int, value: object) -> None:
        """Validate ``value`` and store its nonzeros (general, slower path)."""
        arr = np.asarray(value, dtype=float)
        view = self.views.get(arr.shape)
        if view is not None:
            view[...] = arr
        elif self.idx is not None and (
            arr.shape == self.shape
            or (min(self.shape) <= 1 and arr.ndim <= 2 and arr.size == self.numel)
        ):
            self.nz[:] = arr.reshape(-1, order="F")[self.idx]
        else:
            raise ValueError(
                f"input '{self.name}' (#{index}) expects shape {self.shape} "
                f"({self.numel} elements), got shape {arr.shape}"
            )


class _OutputSpec:
    """Where one output lives in the flat output buffer and how it is returned."""

    __slots__ = ("idx", "numel", "shape", "start", "stop", "view")

    def __init__(self, sp: casadi.Sparsity, start: int, buf: np.ndarray | None = None) -> None:
        self.shape = _output_shape(sp)
        self.numel = sp.numel()
        self.start, self.stop = start, start + sp.nnz()
        dense = sp.is_dense()
        self.idx = None if dense else np.asarray(sp.find(), dtype=np.intp)
        # Dense outputs: a view of the buffer already in the returned shape.
        self.view = (
            buf[self.start : self.stop].reshape(self.shape, order="F")
            if dense and buf is not None
            else None
        )

    def extract(self, flat: np.ndarray) -> np.ndarray:
        """New array holding this output, read from the flat nonzero vector ``flat``."""
        nz = flat[self.start : self.stop]
        if self.idx is not None:
            full = np.zeros(self.numel)
            full[self.idx] = nz
            nz = full
        return nz.reshape(self.shape, order="F").copy()


class _FunctionBase:
    """Argument packing / output unpacking shared by compiled and VM-backed functions.

    Subclasses set ``self._eval``: a zero-argument callable that evaluates ``self._in`` into
    ``self._out`` and returns a nonzero status on failure.
    """

    _eval: Callable[[], int]

    def __init__(self, fn: casadi.Function, flat_in: np.ndarray, flat_out: np.ndarray) -> None:
        self.function = fn
        self.name: str = fn.name()
        self.n_in: int = fn.n_in()
        self.n_out: int = fn.n_out()
        self.name_in: tuple[str, ...] = tuple(fn.name_in())
        self.name_out: tuple[str, ...] = tuple(fn.name_out())
        self.nnz_in: int = flat_in.size
        self.nnz_out: int = flat_out.size
        self._in, self._out = flat_in, flat_out
        self._in_specs: list[_InputSpec] = []
        for i in range(self.n_in):
            start = sum(fn.nnz_in(k) for k in range(i))
            self._in_specs.append(_InputSpec(self.name_in[i], fn.sparsity_in(i), start, flat_in))
        self._out_specs = [
            _OutputSpec(fn.sparsity_out(j), sum(fn.nnz_out(k) for k in range(j)), flat_out)
            for j in range(self.n_out)
        ]
        self._in_views = [spec.views for spec in self._in_specs]
        self._out_views = [spec.view for spec in self._out_specs]
        self._all_dense_out = all(v is not None for v in self._out_views)

    def _merge_kwargs(self, args: tuple, kwargs: dict) -> tuple:
        if len(args) > self.n_in:
            raise ValueError(
                f"{self.name} expects {self.n_in} inputs {self.name_in}, got {len(args)}"
            )
        merged = dict(zip(self.name_in, args, strict=False))
        for key, value in kwargs.items():
            if key not in self.name_in:
                raise ValueError(f"{self.name} has no input named {key!r} (inputs: {self.name_in})")
            if key in merged:
                raise ValueError(f"input {key!r} of {self.name} given more than once")
            merged[key] = value
        missing = [n for n in self.name_in if n not in merged]
        if missing:
            raise ValueError(
                f"{self.name} expects {self.n_in} inputs {self.name_in}; missing {missing}"
            )
        return tuple(merged[n] for n in self.name_in)

    def __call__(self, *args: object, **kwargs: object) -> np.ndarray | tuple[np.ndarray, ...]:
        """Evaluate the function.

        Parameters
        ----------
        *args, **kwargs
            One value per input (numpy array, list or float), by position or by the names
            in :attr:`name_in`.  Matrices are given with their ``(rows, cols)`` shape;
            vectors may also be flat or transposed.  Entries outside a sparse input's
            pattern are ignored.

        Returns
        -------
        numpy.ndarray or tuple of numpy.ndarray
            New arrays: ``(n,)`` for ``n x 1`` outputs, ``(rows, cols)`` otherwise.  A
            single array if the function has one output, else a tuple.

        Raises
        ------
        ValueError
            Wrong number of inputs, unknown keyword or wrongly shaped input.
        RuntimeError
            The evaluation reported an error.
        """
        if kwargs or len(args) != self.n_in:
            args = self._merge_kwargs(args, kwargs)
        # Fast path (inlined, this is the hot loop): the value's shape selects a matching
        # view of the input buffer.  Anything else (sparse inputs, conversions, errors) goes
        # through the general per-input path.
        for value, views in zip(args, self._in_views, strict=False):
            kind = type(value)
            if kind is np.ndarray:
                view = views.get(value.shape)
            elif kind is float or kind is int:  # np.shape(float) costs ~1 us
                view = views.get(())
            else:
                view = views.get(np.shape(value))
            if view is None:
                for i, (val, spec) in enumerate(zip(args, self._in_specs, strict=True)):
                    spec.write(i, val)
                break
            view[...] = value
        if self._eval():
            raise RuntimeError(f"evaluation of {self.name} failed")
        if self._all_dense_out:
            if self.n_out == 1:
                return self._out_views[0].copy()
            return tuple([view.copy() for view in self._out_views])
        outs = tuple(spec.extract(self._out) for spec in self._out_specs)
        return outs[0] if self.n_out == 1 else outs

    def call_flat(self, flat_in: np.ndarray) -> np.ndarray:
        """Evaluate on the concatenated input nonzeros (low-level hot-loop entry point).

        Parameters
        ----------
        flat_in : numpy.ndarray
            1-D array of length :attr:`nnz_in`: nonzeros of all inputs, concatenated
            (column-major within each input).

        Returns
        -------
        numpy.ndarray
            View of the internal flat output buffer (length :attr:`nnz_out`).  It is
            **overwritten by the next call**; copy it if you need to keep it.
        """
        shape = flat_in.shape if type(flat_in) is np.ndarray else np.shape(flat_in)
        if shape != (self.nnz_in,):
            raise ValueError(f"{self.name}.call_flat expects shape ({self.nnz_in},), got {shape}")
        self._in[...] = flat_in
        if self._eval():
            raise RuntimeError(f"evaluation of {self.name} failed")
        return self._out

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, n_in={self.n_in}, n_out={self.n_out})"


class VirtualMachineFunction(_FunctionBase):
    """Fallback with the :class:`CompiledFunction` interface, evaluated by CasADi itself.

    Parameters
    ----------
    fn : casadi.Function
        Function to wrap.

    Attributes
    ----------
    library_path : None
        Always ``None`` (nothing was compiled).
    """

    library_path: Path | None = None

    def __init__(self, fn: casadi.Function) -> None:
        super().__init__(fn, np.zeros(fn.nnz_in()), np.zeros(fn.nnz_out()))
        self._sp_in = [fn.sparsity_in(i) for i in range(self.n_in)]
        self._sp_out = [fn.sparsity_out(j) for j in range(self.n_out)]
        self._eval = self._evaluate

    def _evaluate(self) -> int:
        args = [casadi.DM(sp, s.nz) for sp, s in zip(self._sp_in, self._in_specs, strict=True)]
        res = self.function.call(args)
        for dm, sp, s in zip(res, self._sp_out, self._out_specs, strict=True):
            self._out[s.start : s.stop] = casadi.project(dm, sp).nonzeros()
        return 0


class CompiledFunction(_FunctionBase):
    """A CasADi function compiled to a shared library and called through ctypes.

    Create instances with :func:`compile_function`.

    Attributes
    ----------
    name : str
        Function name.
    n_in, n_out : int
        Number of inputs and outputs.
    name_in, name_out : tuple of str
        Input and output names.
    nnz_in, nnz_out : int
        Lengths of the flat input and output buffers (see ``call_flat``).
    library_path : pathlib.Path
        The cached shared library backing this object.
    function : casadi.Function
        The original function.
    float32 : bool
        The library computes in single precision; its buffers (and ``call_flat``'s
        result) are float32 arrays.
    """

    def __init__(self, fn: casadi.Function, library_path: Path, *, float32: bool = False) -> None:
        real = ctypes.c_float if float32 else ctypes.c_double
        # PyDLL keeps the GIL during the (microsecond) call: slightly cheaper than CDLL, and
        # the buffers cannot change under a running evaluation.
        lib = ctypes.PyDLL(os.fspath(library_path))
        for sym, restype in [
            ("rotorftc_init", ctypes.c_int),
            ("rotorftc_call", ctypes.c_int),
            ("rotorftc_nnz_in", ctypes.c_longlong),
            ("rotorftc_nnz_out", ctypes.c_longlong),
            ("rotorftc_in_ptr", ctypes.POINTER(real)),
            ("rotorftc_out_ptr", ctypes.POINTER(real)),
        ]:
            getattr(lib, sym).argtypes = []
            getattr(lib, sym).restype = restype
        nnz_in, nnz_out = lib.rotorftc_nnz_in(), lib.rotorftc_nnz_out()
        if (nnz_in, nnz_out) != (fn.nnz_in(), fn.nnz_out()):
            raise RuntimeError(f"library {library_path} does not match function {fn.name()}")
        if lib.rotorftc_init() != 0:
            raise RuntimeError(f"initialisation of {library_path} failed")
        # The buffers are static arrays of the library, which ctypes never unloads, so these
        # views stay valid for the life of the process (also during interpreter shutdown).
        flat_in = np.ctypeslib.as_array(lib.rotorftc_in_ptr(), shape=(max(nnz_in, 1),))
        flat_out = np.ctypeslib.as_array(lib.rotorftc_out_ptr(), shape=(max(nnz_out, 1),))
        super().__init__(fn, flat_in[:nnz_in], flat_out[:nnz_out])
        self.library_path = Path(library_path)
        self.float32 = bool(float32)
        self._lib = lib
        self._eval = lib.rotorftc_call


def _generate_source(fn: casadi.Function, float32: bool = False) -> str:
    """C source of ``fn`` plus the rotorftc wrapper (``templates/wrapper.c.in``)."""
    cg = code_generator(_BASENAME, float32=float32)
    cg.add(fn)
    src = cg.dump()
    name = fn.name()
    init = []
    if f"{name}_incref(void)" in src:
        init.append(f"    {name}_incref();")
    if f"{name}_checkout(void)" in src:
        init.append(f"    rotorftc_mem = {name}_checkout();")
        init.append("    if (rotorftc_mem < 0) return 1;")
    bind, offset = [], 0
    for i in range(fn.n_in()):
        bind.append(f"  rotorftc_arg[{i}] = rotorftc_in + {offset};")
        offset += fn.nnz_in(i)
    offset = 0
    for j in range(fn.n_out()):
        bind.append(f"  rotorftc_res[{j}] = rotorftc_out + {offset};")
        offset += fn.nnz_out(j)
    return src + render_template("wrapper.c.in", {
        "NAME": name,
        "N_IN_BUF": max(fn.nnz_in(), 1),
        "N_OUT_BUF": max(fn.nnz_out(), 1),
        "NNZ_IN": fn.nnz_in(),
        "NNZ_OUT": fn.nnz_out(),
        "SZ_ARG": max(fn.sz_arg(), 1),
        "SZ_RES": max(fn.sz_res(), 1),
        "SZ_IW": max(fn.sz_iw(), 1),
        "SZ_W": max(fn.sz_w(), 1),
        "INIT": "\n".join(init),
        "BIND": "\n".join(bind),
    })


def find_compiler(compiler: str | None) -> list[str] | None:
    """The compiler command (``compiler``, else ``$CC``, ``gcc``, ``cc``), or None if none is
    found on ``PATH``."""
    candidates = [compiler] if compiler else [os.environ.get("CC") or "gcc", "cc"]
    for cand in candidates:
        parts = shlex.split(cand)
        exe = shutil.which(parts[0]) if parts else None
        if exe:
            return [exe, *parts[1:]]
    return None


def library_path(name: str, src: str, cmd: Sequence[str], cflags: Sequence[str],
                 cache_dir: str | os.PathLike | None = None) -> Path:
    """The cache entry of the library built from ``src`` with ``cmd`` and ``cflags``.

    The key is the SHA-256 of the source, compiler command, flags, CasADi version and machine
    type, so identical code is built once, even across processes; ``name`` only makes the
    entry readable.
    """
    key = hashlib.sha256("\0".join(
        [src, shlex.join(cmd), shlex.join(cflags), casadi.__version__, platform.machine()]
    ).encode()).hexdigest()
    cache = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    return cache / f"{name}_{key[:24]}{LIB_SUFFIX}"


@contextmanager
def build_lock(target: Path) -> Iterator[None]:
    """Hold the exclusive build lock of the cache entry ``target`` (``<target>.lock``, an
    advisory ``flock``).

    Builders of one function at the same time (the threads of a study's compile phase, Dask
    or pytest-xdist workers sharing the cache) then compile it once: the others wait here and
    find the entry built when they get the lock, so they check the cache again inside it.
    Where there is no lock to take (no ``fcntl`` on Windows, a lock file another user owns in
    a shared cache, a file system without ``flock``) the build goes ahead unlocked, as it did
    before locks: concurrent builders each compile and the last atomic replace wins. On NFS,
    Linux emulates ``flock`` with per-process locks, so there only processes exclude each
    other, not the threads of one.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    fd = -1
    if fcntl is not None:
        try:
            # Read-only is enough for flock, and opens a lock file another user created.
            fd = os.open(target.with_name(target.name + ".lock"), os.O_RDONLY | os.O_CREAT,
                         0o644)
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:
            if fd >= 0:
                os.close(fd)
            fd = -1
    try:
        yield
    finally:
        if fd >= 0:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


T = TypeVar("T")


def cached_or_built(target: Path, load: Callable[[float], T], build: Callable[[], None], *,
                    damaged: Callable[[], None] | None = None) -> T:
    """The cache entry ``target`` loaded, built first if it is missing or unusable.

    ``load(build_seconds)`` loads the entry (0 when it was in the cache) and raises
    ``OSError`` or ``RuntimeError`` for an unusable one; ``build()`` writes it
    (:func:`build_library`). The cache is checked quietly, then again under
    :func:`build_lock` (another builder may have finished meanwhile, or have been between its
    library and its manifest at the first check), where an entry that does not match its
    manifest is damaged: ``damaged()`` is called once before it is rebuilt. The errors of
    ``build`` and of the ``load`` after it propagate.
    """
    loaded = _load_intact(target, load)
    if loaded is not None:
        return loaded
    with build_lock(target):
        loaded = _load_intact(target, load, damaged)
        if loaded is not None:
            return loaded
        start = time.perf_counter()
        build()
        return load(time.perf_counter() - start)


def _load_intact(target: Path, load: Callable[[float], T],
                 damaged: Callable[[], None] | None = None) -> T | None:
    if not target.exists():
        return None
    # Loading a damaged library can kill the process (a truncated .so raises SIGBUS in the
    # dynamic loader), so the entry is checked against its manifest first.
    if cached_entry_intact(target):
        try:
            return load(0.0)
        except (OSError, RuntimeError):
            return None  # unusable cache entry: rebuilt by the caller
    if damaged is not None:
        damaged()
    return None


def build_library(src: str, cmd: Sequence[str], cflags: Sequence[str], target: Path) -> None:
    """Compile ``src`` into the shared library ``target`` atomically (temporary files, then
    ``os.replace``), keeping the source beside it and writing its manifest last.

    Raises
    ------
    RuntimeError
        With the compiler's message, if it fails.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    stem = target.name.removesuffix(LIB_SUFFIX)
    fd, c_tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=".c", dir=target.parent)
    with os.fdopen(fd, "w") as fh:
        fh.write(src)
    fd, so_tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=LIB_SUFFIX, dir=target.parent)
    os.close(fd)
    try:
        proc = subprocess.run(
            [
                *cmd,
                "-shared",
                "-fPIC",
                "-std=c99",
                *cflags,
                "-fvisibility=hidden",
                "-o",
                so_tmp,
                c_tmp,
                "-lm",
            ],
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode != 0:
            msg = (proc.stderr or proc.stdout).strip()
            raise RuntimeError(f"{cmd[0]} exited with {proc.returncode}: {msg[-2000:]}")
        publish(c_tmp, target.with_suffix(".c"))  # keep the source for inspection
        publish(so_tmp, target)
        # Written last: an entry without a matching manifest is never loaded (see
        # cached_entry_intact), so an interrupted or damaged build is rebuilt, not loaded.
        manifest = {"size": target.stat().st_size, "sha256": sha256_of(target)}
        atomic_write_text(_manifest_path(target), json.dumps(manifest) + "\n")
    finally:
        for tmp in (c_tmp, so_tmp):
            if os.path.exists(tmp):
                os.unlink(tmp)


def compile_function(
    fn: casadi.Function,
    *,
    cache_dir: str | os.PathLike | None = None,
    cflags: Sequence[str] = ("-O2",),
    compiler: str | None = None,
    float32: bool = False,
) -> CompiledFunction | VirtualMachineFunction:
    """Compile a CasADi function to a cached shared library and load it.

    Parameters
    ----------
    fn : casadi.Function
        Any code-generatable CasADi function (SX or MX).
    cache_dir : str or os.PathLike, optional
        Library cache directory; defaults to :func:`default_cache_dir`.
    cflags : sequence of str, default ``("-O2",)``
        Extra compiler flags (``-shared -fPIC -std=c99 -fvisibility=hidden`` are always
        passed).  A single string is split like a shell command line.
    compiler : str, optional
        Compiler command; defaults to ``$CC``, then ``gcc``, then ``cc``.
    float32 : bool, default False
        Generate and build in single precision (``casadi_real`` is ``float``). CasADi's
        virtual machine has no single precision, so then there is no fallback.

    Returns
    -------
    CompiledFunction or VirtualMachineFunction
        The compiled function, or, if code generation, compiler lookup, build or loading
        failed, a :class:`VirtualMachineFunction` (after a :class:`RuntimeWarning`).

    Raises
    ------
    RuntimeError
        With ``float32`` when the function cannot be compiled.

    Notes
    -----
    The cache key is the SHA-256 of the generated source, compiler command, flags, CasADi
    version and machine type, so identical functions are only built once, even across
    processes.
    """
    cflags = shlex.split(cflags) if isinstance(cflags, str) else [str(f) for f in cflags]
    cmd = find_compiler(compiler)
    if cmd is None:
        reason = f"C compiler {compiler or os.environ.get('CC') or 'gcc/cc'!r} not found"
        return _fallback(fn, reason, float32)
    try:
        src = _generate_source(fn, float32)
    except RuntimeError as exc:
        return _fallback(fn, f"code generation failed: {exc}", float32)
    target = library_path(fn.name(), src, cmd, cflags, cache_dir)

    def damaged() -> None:
        warnings.warn(f"compiled-function cache entry {target} does not match its manifest "
                      "(damaged, incomplete or from an older rotorftc); rebuilding it",
                      RuntimeWarning, stacklevel=5)

    try:
        return cached_or_built(target, lambda _: CompiledFunction(fn, target, float32=float32),
                               lambda: build_library(src, cmd, cflags, target),
                               damaged=damaged)
    except (OSError, RuntimeError) as exc:
        return _fallback(fn, f"build failed: {exc}", float32)


def _manifest_path(target: Path) -> Path:
    return target.with_name(target.name + ".json")


def cached_entry_intact(target: Path) -> bool:
    """True if ``target`` has the size and SHA-256 its manifest recorded after the build (a
    damaged library can kill the process that loads it, so an entry is checked first)."""
    try:
        manifest = json.loads(_manifest_path(target).read_text())
        return (target.stat().st_size == manifest["size"]
                and sha256_of(target) == manifest["sha256"])
    except (OSError, ValueError, KeyError, TypeError):
        return False


def _fallback(fn: casadi.Function, reason: str, float32: bool = False) -> VirtualMachineFunction:
    if float32:
        raise RuntimeError(f"compile_function({fn.name()!r}, float32=True): {reason}; CasADi's "
                           "virtual machine has no single precision")
    warnings.warn(
        f"compile_function({fn.name()!r}): {reason}; using CasADi's virtual machine instead",
        RuntimeWarning,
        stacklevel=3,
    )
    return VirtualMachineFunction(fn)
