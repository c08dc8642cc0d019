"""Export of the model as CasADi Functions, C code, serialized functions and shared
libraries (docs/export.md).

For users who embed the muscle in their own simulator or optimal-control tool:
:mod:`.functions` builds the DAE of docs/model.md §6, its Jacobians, the outputs and the
steady force–velocity relation as functions of one uniform argument list, as a
parametric set (``p`` an input) and a fixed set (one parameter set baked in);
:mod:`.writing` writes them as C source and header, one ``.casadi`` file per function and
a shared library when a C compiler is present (:func:`export`).
"""
from .functions import (CFLAGS, CODEGEN_OPTIONS, FUNCTIONS, FV_DX, FV_X_HI, FV_X_LO, INPUTS,
                        dae_function_set, fix_parameters, force_velocity_function)
from .writing import (PARAM_SECTIONS, CompileError, WrittenSet, c_label, compile_library,
                      export, find_compiler, load_parameter_file, signature, write_input_file,
                      write_set)

__all__ = ["CFLAGS", "CODEGEN_OPTIONS", "FUNCTIONS", "FV_DX", "FV_X_HI", "FV_X_LO", "INPUTS",
           "dae_function_set", "fix_parameters", "force_velocity_function", "PARAM_SECTIONS",
           "CompileError", "WrittenSet", "c_label", "compile_library", "export",
           "find_compiler", "load_parameter_file", "signature", "write_input_file", "write_set"]
