"""The compiled part of regpipe: Cython kernels, built by ``pip install`` (metadata is in pyproject.toml)."""

from Cython.Build import cythonize
from setuptools import Extension, setup

KERNELS = [
    Extension("regpipe.builtins.indexes._warm_kdtree", ["regpipe/builtins/indexes/_warm_kdtree.pyx"],
              extra_compile_args=["-O3", "-fno-math-errno"]),
    Extension("regpipe.kit._steps", ["regpipe/kit/_steps.pyx"], extra_compile_args=["-O3", "-fno-math-errno"]),
    Extension("regpipe.builtins.coarse._ransac", ["regpipe/builtins/coarse/_ransac.pyx"],
              extra_compile_args=["-O3", "-fno-math-errno"]),
]

setup(ext_modules=cythonize(KERNELS, compiler_directives={"language_level": "3"}))
