"""Code generation, the bottom layer of rotorftc: CasADi functions to C.

Two uses share one set of CasADi options (:mod:`codegen.options`) and the C templates in
``templates/``: compiling a function for the simulator's hot loop (:func:`compile_function`,
a cached shared library called through ctypes, double or single precision) and exporting a
standalone package for a flight computer (:func:`export_function`: source, header, README of
the call signature, example program and Makefile). Beside them: the loop driver that runs a
whole closed loop as generated C (:mod:`codegen.loop`), atomic file writes
(:mod:`codegen.files`), the versions a result records (:mod:`codegen.provenance`) and the
finiteness test of the generated functions' input guards (:mod:`codegen.guards`).

>>> import casadi as ca
>>> from codegen import compile_function
>>> x = ca.SX.sym("x", 2)
>>> f = compile_function(ca.Function("norm2", [x], [ca.dot(x, x)]))
>>> float(f([3.0, 4.0])[0])
25.0
"""

from .export import CFLAGS, UNUSED_PARAMETER_PRAGMA, export_function, generate_c_source
from .files import atomic_write_bytes, atomic_write_text, atomic_writer
from .options import code_generator, codegen_options
from .provenance import package_versions
from .runtime import (
    CompiledFunction,
    VirtualMachineFunction,
    compile_function,
    default_cache_dir,
    to_numpy_output,
)

__all__ = [
    "CFLAGS",
    "UNUSED_PARAMETER_PRAGMA",
    "CompiledFunction",
    "VirtualMachineFunction",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_writer",
    "code_generator",
    "codegen_options",
    "compile_function",
    "default_cache_dir",
    "export_function",
    "generate_c_source",
    "package_versions",
    "to_numpy_output",
]
