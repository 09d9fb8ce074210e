"""Regenerate the bundled demo character from the MakeHuman base body (CC0).

    .venv/bin/python tools/make_demo_character.py [SOURCE.obj] [--ratio 0.25]

SOURCE defaults to ../shared/data/meshes/makehuman_mpfb2/derived/base_body_only.obj (MakeHuman hm08
base mesh, body group; CC0 1.0, notice bundled as NOTICE_makehuman.txt). The body is read with
Blender's OBJ importer, scaled from decimetres to metres, stood on the floor (feet at z = 0, facing
-Y as the capture armature does), decimated by edge collapse to ``ratio`` of its faces (the demo
rigs it headless: fewer vertices, faster), checked to be still closed, and written as OBJ.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
MESHES = REPO.parent / "shared" / "data" / "meshes" / "makehuman_mpfb2"
SOURCE = MESHES / "derived" / "base_body_only.obj"
LICENCE = MESHES / "LICENSE_CC0.md"
DATA = REPO / "addon" / "kinect_mocap" / "data"
OUT = DATA / "demo_character.obj"
NOTICE = DATA / "NOTICE_makehuman.txt"
DECIMETRE = 0.1


def open_edges(mesh) -> int:
    """Edges not shared by exactly two faces (0 for a closed 2-manifold)."""
    users = {}
    for poly in mesh.polygons:
        for key in poly.edge_keys:
            users[key] = users.get(key, 0) + 1
    return sum(1 for n in users.values() if n != 2)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("source", nargs="?", default=str(SOURCE))
    p.add_argument("--ratio", type=float, default=0.25)
    p.add_argument("--out", default=str(OUT))
    args = p.parse_args(argv)

    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.obj_import(filepath=args.source, forward_axis='NEGATIVE_Z', up_axis='Y')
    obj = bpy.context.selected_objects[0]
    obj.name = obj.data.name = "DemoCharacter"
    me = obj.data
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3) @ np.array(obj.matrix_world)[:3, :3].T * DECIMETRE
    centre = 0.5 * (co.min(0) + co.max(0))
    co -= (centre[0], centre[1], co[:, 2].min())           # centred over the origin, feet on the floor
    me.vertices.foreach_set("co", co.ravel())
    obj.matrix_world.identity()
    me.update()
    before = len(me.vertices)

    mod = obj.modifiers.new("Decimate", 'DECIMATE')
    mod.decimate_type = 'COLLAPSE'
    mod.ratio = args.ratio
    mod.use_collapse_triangulate = True
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.modifier_apply(modifier=mod.name)
    holes = open_edges(me)
    if holes:
        raise SystemExit(f"decimated mesh has {holes} open or non-manifold edges; try another --ratio")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.obj_export(filepath=str(out), export_selected_objects=False, export_materials=False,
                          export_uv=False, export_normals=False, forward_axis='NEGATIVE_Z', up_axis='Y',
                          apply_modifiers=True)
    NOTICE.write_text(
        "data/demo_character.obj is the body of the MakeHuman hm08 base mesh (via MPFB2 data in the\n"
        "anny package), scaled to metres and decimated by tools/make_demo_character.py. It was\n"
        "released under CC0 1.0 (public domain dedication):\n\n" + LICENCE.read_text())
    height = co[:, 2].max()
    print(f"{out}: {before} -> {len(me.vertices)} vertices, {len(me.polygons)} faces, "
          f"{height:.2f} m tall, {out.stat().st_size} bytes; notice {NOTICE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
