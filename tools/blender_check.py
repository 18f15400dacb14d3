"""Import a glTF/GLB in headless Blender and report what it made, as JSON.

Usage: blender -b --factory-startup --python tools/blender_check.py -- FILE.glb OUT.json

Writes {"bones", "vertex_groups", "vertices", "armatures", "meshes", "bone_names",
"vertex_group_names", "actions", "mirrored_bones"} (counts summed over all objects; "mirrored_bones" are the
bones whose Blender-flipped name, ``foo.L`` <-> ``foo.R``, is another bone). Exits nonzero on failure.
"""

import json
import sys
import traceback

import numpy

# Blender 3.4's glTF importer still calls numpy.bool, which numpy >= 1.24 removed (DESIGN §9).
if "bool" not in vars(numpy):  # vars(): plain getattr would emit numpy's FutureWarning
    numpy.bool = bool

import bpy  # noqa: E402


def main() -> int:
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    if len(argv) != 2:
        print("usage: blender -b --factory-startup --python tools/blender_check.py -- FILE.glb OUT.json")
        return 2
    path, out = argv
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=path)
    armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    result = {
        "bones": sum(len(a.data.bones) for a in armatures),
        "vertex_groups": sum(len(m.vertex_groups) for m in meshes),
        "vertices": sum(len(m.data.vertices) for m in meshes),
        "armatures": len(armatures),
        "meshes": len(meshes),
        "bone_names": [b.name for a in armatures for b in a.data.bones],
        "vertex_group_names": [g.name for m in meshes for g in m.vertex_groups],
        "actions": len(bpy.data.actions),
    }
    # Blender's own left/right pairing (what Symmetrize and X-mirror use): a bone is mirrored when the name
    # bpy.utils.flip_name gives it (foo.L <-> foo.R) is another bone of the armature.
    names = set(result["bone_names"])
    flipped = {n: bpy.utils.flip_name(n) for n in result["bone_names"]}
    result["mirrored_bones"] = sorted(n for n, f in flipped.items() if f != n and f in names)
    with open(out, "w") as f:
        json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    try:
        code = main()
    except Exception:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    # Blender ignores the script's exit status unless the process exits here.
    import os

    os._exit(code)
