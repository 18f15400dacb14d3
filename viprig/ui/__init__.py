"""The ViP-Rig web app (Gradio): upload a mesh, sketch a skeleton, paint rigidity, download a rigged GLB.

    viprig app [--host 127.0.0.1] [--port 7860] [--share] [--example NAME] [--weights DIR]
    python app.py ...                       # the same, from a checkout

The UI only: every handler (`viprig.ui.handlers`) delegates to `viprig`. Nothing loads models on import,
so tests build the demo around any `Rigger` with `build_demo` and launch it with `launch`. Gradio loads
only when something from `handlers` or `layout` is first used, so ``viprig --help`` stays quick.
"""

from __future__ import annotations

import argparse
import importlib
import logging
from collections.abc import Callable

DEFAULT_EXAMPLE = "synth_biped.glb"
_LAZY = {"HEAD": "canvas", "EXAMPLES": "handlers", "METHODS": "handlers", "Handlers": "handlers",
         "example_names": "handlers", "build_demo": "layout"}  # fmt: skip

__all__ = [
    "DEFAULT_EXAMPLE", "EXAMPLES", "HEAD", "METHODS", "Handlers", "add_arguments", "build_demo",
    "example_names", "launch", "serve",
]  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the app's options (``--host --port --share --example --weights``) to a parser.

    Args:
        parser: the parser of ``app.py`` or of the ``viprig app`` subcommand.

    Returns:
        The same parser.
    """
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0 for the network)")
    parser.add_argument("--port", type=int, default=7860)
    parser.add_argument("--share", action="store_true", help="create a public gradio.live link")
    parser.add_argument("--example", default=None, help=f"example to load on start (default: {DEFAULT_EXAMPLE})")
    parser.add_argument("--weights", default=None, help="checkpoint folder (default: the embedded weights)")
    return parser


def launch(demo, **kwargs):
    """Queue and launch a demo from `build_demo` with the page script its buttons rely on.

    Args:
        demo: the ``gr.Blocks`` from `build_demo`.
        **kwargs: passed to ``demo.launch`` (``server_name``, ``server_port``, ``share``, ``prevent_thread_lock``…).

    Returns:
        What ``demo.launch`` returns.
    """
    from .canvas import HEAD

    return demo.queue().launch(head=HEAD, **kwargs)


def serve(args: argparse.Namespace, loader: Callable | None = None, error: Callable[[str], None] | None = None) -> None:
    """Load the weights, build the app and serve it until interrupted.

    Args:
        args: parsed `add_arguments` options.
        loader: ``loader(weights_dir_or_None) -> Rigger``; default `viprig.load`.
        error: called with a message for a bad option (e.g. ``parser.error``); default raises SystemExit.

    Raises:
        SystemExit: for an unknown ``--example`` when no ``error`` callback exits first.
    """
    from .handlers import example_names
    from .layout import build_demo

    logging.basicConfig(level=logging.INFO)
    names = example_names()
    if args.example is not None and args.example not in names:
        message = f"unknown example '{args.example}'; choose from: {', '.join(names) or '(none installed)'}"
        (error or _exit)(message)
        raise SystemExit(2)
    if loader is None:
        from ..pipeline import load as loader
    rigger = loader(args.weights)
    default = DEFAULT_EXAMPLE if DEFAULT_EXAMPLE in names else (names[0] if names else None)
    demo = build_demo(rigger, example=args.example or default)
    launch(demo, server_name=args.host, server_port=args.port, share=args.share)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _exit(message: str) -> None:
    raise SystemExit(f"viprig app: error: {message}")
