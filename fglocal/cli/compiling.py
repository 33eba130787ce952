"""``fglocal compile``: compile the numba kernels now, so long jobs run compiled from their first solve."""

from __future__ import annotations

import argparse

EXAMPLES = """example:
  fglocal compile
"""


def add_parser(commands) -> None:
    compile_ = commands.add_parser(
        "compile", help="compile the numba kernels ahead of use (about a minute once; sweeps, networks and benchmarks then run compiled from the start)",
        description="Compile every numba kernel into numba's on-disk cache. Not needed for a first solve: kernels run as numpy until "
                    "compiling pays for itself (FGLOCAL_COMPILED=auto|always|never sets the policy).",
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    compile_.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from fglocal.pipeline.compile import compile_kernels

    report = compile_kernels()
    kernels = ", ".join(f"{name} ({count})" for name, count in report.specialisations.items())
    print(f"compiled or loaded in {report.seconds:.1f} s: {kernels}")
    return 0
