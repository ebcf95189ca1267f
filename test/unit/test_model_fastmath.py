"""Every compiled model kernel names the model's fast-math flags itself (issue 25).

numba lets a kernel compiled without ``fastmath`` inherit its caller's flags, and keeps the
first compilation of a signature for every later caller: a model kernel without the flags
would compile one way when the model calls it first and another way when other code does, and
a kernel outside the model called from the model would be compiled with the model's flags for
everyone. So each ``@njit`` of ``origami_ros/model`` must set ``fastmath=FASTMATH``, and no
model kernel may call a compiled function from outside the package's model (the environment's
and planner's kernels stay bit for bit with their numpy references, which their own tests
check).
"""
import ast
import importlib
from pathlib import Path

import numba
import pytest

import origami_ros.model as model_pkg
from origami_ros.model.layout import FASTMATH

MODEL_DIR = Path(model_pkg.__file__).parent
FILES = sorted(p for p in MODEL_DIR.glob('*.py') if p.name != '__init__.py')


def _njit_decorators(tree: ast.Module):
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef):
            for dec in node.decorator_list:
                if isinstance(dec, ast.Call) and getattr(dec.func, 'id', None) == 'njit':
                    yield node.name, dec
                elif getattr(dec, 'id', None) == 'njit':
                    yield node.name, None


def test_the_flags_are_contraction_and_reciprocal_only():
    # nothing that assumes away NaN, infinity or signed zeros: the kernels test for them
    assert FASTMATH == {'contract', 'arcp'}


@pytest.mark.parametrize('path', FILES, ids=lambda p: p.name)
def test_every_model_kernel_sets_the_flags(path):
    tree = ast.parse(path.read_text())
    for name, dec in _njit_decorators(tree):
        assert dec is not None, f'{path.name}:{name}: bare @njit, no fastmath=FASTMATH'
        kw = {k.arg: k.value for k in dec.keywords}
        assert 'fastmath' in kw, f'{path.name}:{name}: @njit without fastmath=FASTMATH'
        assert ast.unparse(kw['fastmath']) in ('FASTMATH', 'ly.FASTMATH'), (
            f'{path.name}:{name}: fastmath={ast.unparse(kw["fastmath"])}, not FASTMATH')


@pytest.mark.parametrize('path', FILES, ids=lambda p: p.name)
def test_compiled_kernels_carry_the_flags_and_call_only_model_kernels(path):
    mod = importlib.import_module(f'origami_ros.model.{path.stem}')
    kernels = [obj for obj in vars(mod).values()
               if isinstance(obj, numba.core.registry.CPUDispatcher)]
    for k in kernels:
        if k.py_func.__module__ != mod.__name__:
            # imported into this module: it must itself be a model kernel
            assert k.py_func.__module__.startswith('origami_ros.model.'), (
                f'{mod.__name__} uses the compiled {k.py_func.__module__}.{k.__name__}')
            continue
        assert k.targetoptions.get('fastmath') == FASTMATH, k.__name__
