"""Command line: the app's steps without a browser (DESIGN §1).

    viprig render MESH -o view.png [--view NAME]        # the canvas a person draws on
    viprig rig MESH [--skeleton-prompt PNG] [--rigidity-prompt PNG] [--view NAME]
               [--seed N] -o OUT.glb [--rignet DIR]
    viprig app [--host H] [--port P] [--share] [--example NAME] [--weights DIR]   # the web app

(``viprig`` is the console command set-up installs; ``python -m viprig`` is the same.)

Prompts are drawings over the rendering of the same view (the composite, or the strokes alone as
RGBA); ``render`` prints the view it used so the drawing and the rig agree. A `RigError` is
printed as one line on stderr and the exit status is 2; there is no traceback for a person's mistake.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

from PIL import Image, UnidentifiedImageError

from .errors import RigError

EXIT_USER_ERROR = 2


def main(argv: list[str] | None = None) -> int:
    """Run the command line.

    Args:
        argv: arguments without the program name (defaults to ``sys.argv[1:]``).

    Returns:
        The exit status: 0 on success, 2 for an error the person can fix.
    """
    args = _parser().parse_args(argv)
    try:
        args.run(args)
    except RigError as exc:
        print(f"viprig: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    return 0


def _parser() -> argparse.ArgumentParser:
    from .view import View

    views = ", ".join(View.CANONICAL)
    parser = argparse.ArgumentParser(prog="viprig", description="Visual-prompted rigging.")
    sub = parser.add_subparsers(required=True, metavar="COMMAND")

    render = sub.add_parser("render", help="render the view a person draws prompts on")
    render.add_argument("mesh", help="mesh file (.glb .gltf .obj .ply .stl .off)")
    render.add_argument("-o", "--output", required=True, help="PNG to write")
    render.add_argument("--view", default=None, help=f"view name ({views}); default: automatic")
    render.add_argument("--skeleton", action="store_true", help="draw the file's own rig on the rendering")
    render.set_defaults(run=_render)

    rig = sub.add_parser("rig", help="generate a skeleton and skinning weights, write a rigged GLB")
    rig.add_argument("mesh", help="mesh file (.glb .gltf .obj .ply .stl .off)")
    rig.add_argument("-o", "--output", required=True, help="rigged .glb, or rig.txt for RigNet format")
    rig.add_argument("--skeleton-prompt", type=Path, help="skeleton drawing (PNG) over the rendering")
    rig.add_argument("--rigidity-prompt", type=Path, help="rigidity painting (PNG) over the rendering")
    rig.add_argument("--view", default=None, help=f"view the prompts were drawn on ({views}); default: automatic")
    rig.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    rig.add_argument("--temperature", type=float, default=None, help="sampling temperature")
    rig.add_argument("--max-joints", type=int, default=None, help="upper bound on generated joints")
    rig.add_argument(
        "--free",
        action="store_true",
        help="decode the learned model as trained, not held to the drawn joints (no sketch guidance)",
    )
    rig.add_argument("--rignet", type=Path, default=None, help="also write RigNet rig.txt + .obj into DIR")
    rig.add_argument("--weights", default=None, help="checkpoint folder (default: embedded weights)")
    rig.set_defaults(run=_rig)

    from .ui import add_arguments  # gradio-free: it loads only when `app` builds the page

    app = add_arguments(sub.add_parser("app", help="serve the web app (sketch, paint, export in a browser)"))
    app.set_defaults(run=lambda args: _app(args, app))
    return parser


def _app(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    from .ui import serve

    serve(args, error=parser.error)


def _image(path: Path | None, what: str) -> Image.Image | None:
    if path is None:
        return None
    try:
        with Image.open(path) as img:
            img.load()
            return img.copy()
    except FileNotFoundError:
        raise RigError(f"No {what} image at '{path}'. Check the path.") from None
    except (UnidentifiedImageError, OSError) as exc:
        raise RigError(f"Could not read the {what} '{path}' as an image ({exc}); save it as PNG.") from None


def _render(args: argparse.Namespace) -> None:
    from .mesh import load_mesh
    from .render import render
    from .rig_io import try_load_rig
    from .view_select import CANVAS_SIZE, choose_view

    skeleton = None
    if args.skeleton:
        rig = try_load_rig(Path(args.mesh))
        if rig is None:
            raise RigError(f"'{args.mesh}' holds no rig to draw; drop --skeleton.")
        mesh, skeleton = rig.mesh, rig.skeleton
    else:
        mesh = load_mesh(args.mesh)
    # No skeleton in the choice: `rig` must find the same view from the mesh and the printed name alone.
    view = choose_view(mesh, args.view)
    canvas = replace(view, size=CANVAS_SIZE)
    if skeleton is not None:
        from .prompts.skeletal import skeleton_prompt

        image = skeleton_prompt(mesh, skeleton, canvas)
    else:
        image = render(mesh, canvas)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    image.save(out)
    size = "x".join(str(s) for s in image.size)
    print(f"wrote {out} ({size}, view '{getattr(view, 'name', view)}'); draw on it, then pass --view to 'rig'")


def _rig(args: argparse.Namespace) -> None:
    from .mesh import load_mesh
    from .pipeline import load
    from .prompts.drawing import read_rigidity_drawing, read_skeleton_drawing
    from .rig import Rig
    from .view_select import choose_view

    out = Path(args.output)
    if out.suffix.lower() not in (".glb", ".txt"):
        raise RigError(f"-o must end with .glb (rigged glTF) or .txt (RigNet rig.txt); got '{out.name}'.")
    skeleton_drawing = _image(args.skeleton_prompt, "skeleton prompt")
    rigidity_drawing = _image(args.rigidity_prompt, "rigidity prompt")
    mesh = load_mesh(args.mesh)
    rigger = load(args.weights)
    print(f"weights: {rigger.description}", file=sys.stderr)
    view = choose_view(mesh, args.view, rigger=rigger)
    # Drawings may be at the canvas size of `render`; the readers snap colours and scale to the view.
    skeleton_prompt = None if skeleton_drawing is None else read_skeleton_drawing(skeleton_drawing, size=view.size)
    rigidity_prompt = None if rigidity_drawing is None else read_rigidity_drawing(rigidity_drawing, size=view.size)
    decode = {k: v for k, v in (("temperature", args.temperature), ("max_joints", args.max_joints)) if v is not None}
    if args.free:
        decode["guidance"] = False

    start = time.perf_counter()
    skeleton = rigger.generate_skeleton(mesh, prompt=skeleton_prompt, view=view, seed=args.seed, **decode)
    print(f"skeleton: {skeleton.num_joints} joints ({time.perf_counter() - start:.1f} s)", file=sys.stderr)
    start = time.perf_counter()
    weights = rigger.predict_skinning(mesh, skeleton, prompt=rigidity_prompt, view=view)
    print(f"skinning: {weights.shape[0]} vertices ({time.perf_counter() - start:.1f} s)", file=sys.stderr)

    rig = Rig(mesh=mesh, skeleton=skeleton, weights=weights)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".glb":
        print(f"wrote {rig.export_glb(out)}")
    else:
        txt, obj = rig.save_rignet(out.parent, name=out.stem.removesuffix("_rig") or "model")
        if Path(txt) != out:  # RigNet names it NAME_rig.txt; the person asked for this exact name
            Path(txt).replace(out)
        print(f"wrote {out} {obj}")
    if args.rignet is not None:
        print("wrote " + " ".join(str(p) for p in rig.save_rignet(args.rignet, name=Path(args.mesh).stem)))


if __name__ == "__main__":
    sys.exit(main())
