"""The one compiled part, the steady lane (mocapd/fastpath/_lane.c; see mocapd/fastpath/lane.py).

Everything else is in pyproject.toml. The extension is optional: where it cannot be built (no
C compiler), the install goes on and the daemon runs its pure-Python path, which gives the
same frames and payloads, at several times the CPU.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "mocapd.fastpath._lane",
            ["mocapd/fastpath/_lane.c"],
            # No fused multiply-add: the lane's arithmetic must round as numpy's does.
            extra_compile_args=["-O2", "-ffp-contract=off", "-std=c11", "-Wall", "-Wextra"],
            libraries=["m"],
            optional=True,
        )
    ]
)
