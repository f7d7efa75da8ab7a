"""Build of the optional compiled kernel ``multical._kernel`` (everything else is in
pyproject.toml). ``optional=True``: where no C compiler is available the install goes on and
the package runs its pure-numpy path (docs/benchmarks.md, issue 20 item 4)."""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "multical._kernel",
            ["multical/_kernel.c"],
            extra_compile_args=["-O3"],
            optional=True,
        )
    ]
)
