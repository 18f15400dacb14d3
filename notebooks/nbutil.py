"""Small helpers the notebooks share: finding the repository, a work folder, showing figures and images.

Not part of the library: everything the notebooks demonstrate is imported from `viprig` itself.
Environment variables read here:

- ``VIPRIG_SCALE``: ``tiny`` (CI, a few minutes for all notebooks) or ``small`` (minutes to an hour).
- ``VIPRIG_WORK``: folder for generated data and trained models (default: a fresh temporary folder).
- ``VIPRIG_FIGURES``: ``png`` (default; plotly figures saved as static PNGs through kaleido, small and
  visible on GitHub) or ``interactive`` (plotly's own JSON output, rotatable in Jupyter).
- ``VIPRIG_THREADS``: torch threads (default 1 at ``tiny``, torch's own default otherwise).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")  # before anything imports pyrender / PyOpenGL
os.environ.setdefault("TQDM_DISABLE", "1")  # progress bars would fill the saved outputs
warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm.auto without ipywidgets
warnings.filterwarnings("ignore", message="The kopts argument is ignored")  # kaleido's kept-alive browser

SCALES = ("tiny", "small")


def find_repo(start: Path | None = None) -> Path:
    """The repository root (the folder holding ``viprig/``), searched upwards from ``start`` or the cwd."""
    here = (start or Path.cwd()).resolve()
    for p in (here, *here.parents):
        if (p / "viprig" / "__init__.py").is_file():
            return p
    raise RuntimeError(f"no viprig/ package above {here}; start the notebook inside the repository")


REPO = find_repo(Path(__file__).parent)
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def setup(scale: str, name: str) -> Path:
    """Check the scale, set torch threads, and return the notebook's work folder."""
    if scale not in SCALES:
        raise ValueError(f"VIPRIG_SCALE must be one of {SCALES}; got {scale!r}")
    import torch

    threads = os.environ.get("VIPRIG_THREADS", "1" if scale == "tiny" else "")
    if threads:
        torch.set_num_threads(int(threads))
    root = os.environ.get("VIPRIG_WORK")
    work = Path(root) / name if root else Path(tempfile.mkdtemp(prefix=f"viprig-{name}-"))
    work.mkdir(parents=True, exist_ok=True)
    return work


class Clock:
    """Wall time since the notebook started, for the closing line."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    def __str__(self) -> str:
        return f"{time.perf_counter() - self.t0:.0f} s"


_kaleido_started = False


def show(fig, width: int = 520, height: int = 440) -> None:
    """Display a plotly figure as a PNG (``VIPRIG_FIGURES=png``) or as an interactive figure."""
    from IPython.display import Image as IPImage
    from IPython.display import display

    global _kaleido_started
    if os.environ.get("VIPRIG_FIGURES", "png") == "png":
        try:
            import kaleido

            if not _kaleido_started:  # one browser for all figures: ~1 s per figure instead of ~5 s
                kaleido.start_sync_server(silence_warnings=True)
                _kaleido_started = True
            display(IPImage(fig.to_image(format="png", width=width, height=height)))
            return
        except Exception as err:  # no Chrome for kaleido: fall back to the interactive figure
            print(f"(static export failed: {type(err).__name__}: {err}; showing the interactive figure)")
    fig.update_layout(width=width, height=height)
    fig.show(renderer="plotly_mimetype")  # JSON only, never the 4 MB plotly.js bundle


def grid(images, labels=None, cols: int = 4, width: int = 200):
    """Tile PIL images (resized to ``width``) with a caption under each, as one PNG for `display`.

    Returns an `IPython.display.Image` (PNG only: displaying a PIL image directly stores a JPEG too).
    """
    import io

    from IPython.display import Image as IPImage
    from PIL import Image, ImageDraw

    labels = list(labels) if labels is not None else [""] * len(images)
    tiles = [im.convert("RGB").resize((width, round(im.height * width / im.width))) for im in images]
    cap = 14 * max(1, max(str(s).count("\n") + 1 for s in labels))
    h = max(t.height for t in tiles) + cap + 4
    cols = min(cols, len(tiles))
    rows = -(-len(tiles) // cols)
    sheet = Image.new("RGB", (cols * width, rows * h), "white")
    draw = ImageDraw.Draw(sheet)
    for i, (t, s) in enumerate(zip(tiles, labels)):
        x, y = (i % cols) * width, (i // cols) * h
        sheet.paste(t, (x, y))
        draw.multiline_text((x + 4, y + t.height + 2), str(s), fill="black", spacing=2)
    buf = io.BytesIO()
    sheet.save(buf, format="PNG", optimize=True)
    return IPImage(buf.getvalue())


def shutdown() -> None:
    """Stop kaleido's browser if `show` started it."""
    global _kaleido_started
    if _kaleido_started:
        import kaleido

        kaleido.stop_sync_server(silence_warnings=True)
        _kaleido_started = False
