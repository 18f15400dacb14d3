"""ViP-Rig web app: upload a mesh, sketch a skeleton, paint rigidity, download a rigged GLB (DESIGN §1).

    python app.py [--host 127.0.0.1] [--port 7860] [--share] [--example NAME] [--weights DIR]

A launcher only (the same as ``viprig app``): parse the options, load the weights, build the page and
launch it. The page lives in `viprig.ui`; ``build_demo``, ``example_names`` and ``METHODS`` are re-exported
here for scripts that import this file.
"""

import argparse
import sys

from viprig.pipeline import load
from viprig.ui import METHODS, add_arguments, build_demo, example_names, serve  # noqa: F401


def main(argv: list[str] | None = None) -> None:
    """Parse the command line, load the weights, launch.

    Args:
        argv: options without the program name (default ``sys.argv[1:]``).
    """
    parser = add_arguments(argparse.ArgumentParser(description="ViP-Rig web app"))
    args = parser.parse_args(argv)
    # `load` is looked up here at call time, so a test can stand in models by setting ``app.load``.
    serve(args, loader=lambda weights: load(weights), error=parser.error)


if __name__ == "__main__":
    main(sys.argv[1:])
