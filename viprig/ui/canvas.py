"""Send a drawing pad's canvas, as the person sees it, with the button that acts on it.

Why: Gradio's `gr.ImageEditor` sends an event either its canvas or, when it believes the person has not
edited since the server last set its value, that server value again. It clears that belief whenever it
starts loading a value the server sent (a cleared pad, a projected skeleton) and counts no stroke drawn
before the load finishes as an edit. On a busy machine the load takes seconds, so a skeleton drawn right
after *Clear drawing* went to the server as the cleared pad: "The pad is empty". The editor's own
``get_data`` gives no way to ask for the canvas.

So the page keeps every editor Gradio mounts (`HEAD`; Gradio hands each to ``window.editor``), and the
buttons that read a pad run `read_canvas_js` first: it renders that pad's stroke layers from the canvas
at the moment of the click and puts them, as PNG data URLs, into a hidden input of the same event. The
handler reads those (`pad_with_canvas`) instead of the editor's layers. Without the script (an API
client, or an editor the script cannot find) the hidden input is empty and the editor's value is used.
"""

from __future__ import annotations

import base64
import binascii
import io
import json

from PIL import Image, UnidentifiedImageError

from ..errors import RigError

_PREFIX = "data:image/png;base64,"
MAX_CANVAS_BYTES = 8 << 20  # a 512 px RGBA layer is well under 1 MB even uncompressed
MAX_CANVAS_SIDE = 4096

HEAD = """<script>
(() => {
  // Gradio's ImageEditor assigns each editor it creates to window.editor, so the last one wins;
  // keep them all, so that a button can render its own pad's canvas (viprig/ui/canvas.py).
  if (window.__viprigEditors) return;
  const editors = (window.__viprigEditors = []);
  let last = window.editor;
  Object.defineProperty(window, "editor", {
    configurable: true,
    get() { return last; },
    set(value) { last = value; if (value && !editors.includes(value)) editors.push(value); },
  });
})();
</script>"""


def read_canvas_js(elem_id: str, index: int) -> str:
    """The ``js`` of an event that reads pad ``elem_id``: it puts the canvas layers into input ``index``.

    Args:
        elem_id: the pad's ``elem_id``.
        index: position, among the event's inputs, of the hidden text input that carries the canvas.

    Returns:
        JavaScript source for ``.click(..., js=...)``; it returns the inputs with that one replaced by
        a JSON list of PNG data URLs, or by "" when the pad's editor cannot be found or read.
    """
    return f"""async (...args) => {{
  const root = document.getElementById({json.dumps(elem_id)});
  const editor = (window.__viprigEditors || []).slice().reverse().find(
    (e) => e && e.target_element && e.target_element.isConnected && root && root.contains(e.target_element));
  args[{index}] = "";
  if (!editor || typeof editor.get_blobs !== "function") return args;
  try {{
    const blobs = await editor.get_blobs();
    const url = (blob) => new Promise((resolve, reject) => {{
      const reader = new FileReader();
      reader.onload = () => resolve(reader.result);
      reader.onerror = () => reject(reader.error);
      reader.readAsDataURL(blob);
    }});
    args[{index}] = JSON.stringify(await Promise.all((blobs.layers || []).filter(Boolean).map(url)));
  }} catch (err) {{
    console.warn("viprig: could not read the canvas of #{elem_id}; sending the editor's value", err);
  }}
  return args;
}}"""


def pad_with_canvas(pad: dict | None, canvas: str | None) -> dict | None:
    """The pad value to read: the editor's, with its layers replaced by the browser's canvas when it sent them.

    Args:
        pad: the `gr.ImageEditor` value (``{"background", "layers", "composite"}``) or None.
        canvas: what `read_canvas_js` put in the hidden input: a JSON list of PNG data URLs (the canvas's
            stroke layers), or "" / None when the browser sent none.

    Returns:
        ``pad`` unchanged when there is no canvas, else a pad dict whose layers are the canvas layers
        (no composite: the strokes and the server's rendering are all a reader needs).

    Raises:
        RigError: when the canvas is not what the page sends (not JSON, not PNG data URLs, too big).
    """
    if not canvas:
        return pad
    if len(canvas) > MAX_CANVAS_BYTES:
        raise RigError("The drawing sent by the browser is too large; reload the page and draw again.")
    try:
        urls = json.loads(canvas)
        if not isinstance(urls, list) or not all(isinstance(u, str) and u.startswith(_PREFIX) for u in urls):
            raise ValueError("not a list of PNG data URLs")
        layers = []
        for u in urls:
            with Image.open(io.BytesIO(base64.b64decode(u[len(_PREFIX) :], validate=True))) as img:
                if max(img.size) > MAX_CANVAS_SIDE:  # checked before decoding the pixels
                    raise ValueError(f"{img.size[0]}x{img.size[1]} pixels")
                layers.append(img.convert("RGBA"))
    except (ValueError, binascii.Error, UnidentifiedImageError, OSError) as exc:
        raise RigError(f"Could not read the drawing the browser sent ({exc}); reload the page and try again.") from None
    return {"background": (pad or {}).get("background"), "layers": layers, "composite": None}
