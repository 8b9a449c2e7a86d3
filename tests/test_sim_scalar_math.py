"""The simulator's transcendental functions: math.* element by element, and the only ones the sim
modules use (numpy's own pick SIMD kernels by CPU, see sdmtool/sim/scalar_math.py)."""

import ast
import math
from pathlib import Path

import numpy as np

from sdmtool.sim import scalar_math as libm

SIM = Path(libm.__file__).parent
# numpy ufuncs with CPU-dispatched float64 kernels (SVML on AVX-512) or that may get them.
DISPATCHED = {"sin", "cos", "tan", "exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "arcsin",
              "arccos", "arctan", "arctan2", "sinh", "cosh", "tanh", "arcsinh", "arccosh", "arctanh",
              "power", "float_power", "cbrt"}


def test_each_function_is_math_element_by_element():
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-20, 20, (40, 3)), rng.uniform(-20, 20, (40, 3))
    for ours, ref in ((libm.sin, math.sin), (libm.cos, math.cos), (libm.tan, math.tan),
                      (libm.exp, math.exp)):
        got = ours(x)
        assert got.dtype == np.float64 and got.shape == x.shape
        assert got.tolist() == [[ref(v) for v in row] for row in x.tolist()], ours.__name__
    assert libm.arctan2(x, y).tolist() == [[math.atan2(a, b) for a, b in zip(r, s, strict=True)]
                                           for r, s in zip(x.tolist(), y.tolist(), strict=True)]
    f = rng.uniform(0, 1, (50, 1))
    cubed = libm.power(f, 3)  # broadcasts like numpy: (50, 1) against a scalar
    assert cubed.shape == (50, 1) and cubed[:, 0].tolist() == [math.pow(v, 3.0) for v in f[:, 0]]


def test_scalars_stay_numpy_scalars_and_empty_arrays_work():
    assert isinstance(libm.sin(0.5), np.float64) and libm.sin(0.5) == math.sin(0.5)
    assert libm.cos(np.float64(0.25)) == math.cos(0.25)
    assert libm.exp(np.zeros((2, 0))).shape == (2, 0)
    assert libm.arctan2([1.0, -1.0], 0.0).tolist() == [math.pi / 2, -math.pi / 2]


def _numpy_transcendentals(path: Path) -> list[str]:
    """`np.<dispatched ufunc>` and `x ** k` (numpy's power unless k is 2) in one module."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id == "np" and node.attr in DISPATCHED):
            found.append((node.lineno, f"{path.name}:{node.lineno} np.{node.attr}"))
        if (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow)
                and not (isinstance(node.right, ast.Constant) and node.right.value == 2)):
            found.append((node.lineno, f"{path.name}:{node.lineno} ** {ast.unparse(node.right)}"))
    return [text for _, text in sorted(found)]


def test_sim_modules_take_transcendentals_from_scalar_math():
    modules = [p for p in sorted(SIM.glob("*.py")) if p.name != "scalar_math.py"]
    assert len(modules) >= 7
    found = [hit for path in modules for hit in _numpy_transcendentals(path)]
    assert not found, f"use sdmtool.sim.scalar_math, numpy's kernels depend on the CPU: {found}"


def test_the_scan_finds_what_it_looks_for(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("import numpy as np\na = np.exp(1.0)\nb = a ** 3\nc = a ** 2\nd = np.sqrt(a)\n")
    assert _numpy_transcendentals(module) == ["m.py:2 np.exp", "m.py:3 ** 3"]
