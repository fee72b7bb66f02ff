"""hairlab's exports imported by Blender's own importers, measured against strands.parquet.

Writes a small synthetic capture's strands as USD (``hair.usda``), Alembic (``hair.abc``, Y up
and metres as Blender's Alembic importer expects, and the Unreal default, centimetres Z up) and
glTF (``hair.glb``), then imports each with Blender as a Python module (bpy, which needs
numpy < 2 and so lives in its own interpreter, given by ``--blender-python``) and prints, per
file and object, the largest distance between Blender's points and hairlab's strands at the same
frame, and what Blender made of the file (object types, materials, images)::

    python3 -m venv .blender-venv && .blender-venv/bin/pip install bpy==4.5.* "numpy<2"
    .venv/bin/python benchmarks/dcc_import.py --blender-python .blender-venv/bin/python
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

WORKER = r"""
import json, sys
import numpy as np
import bpy

d = sys.argv[1]
fps = float(sys.argv[2])
truth = np.load(d + "/truth.npz")  # per group ("captured", ..., "all") and frame: hairlab's points, in file order
frames = sorted({int(k.split("_")[-1]) for k in truth.files})

def want(kinds, f):
    return truth[("all" if len(kinds) > 1 else kinds[0]) + f"_{f}"]

def reset():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = round(fps), round(fps) / fps

def points(o):
    ev = o.evaluated_get(bpy.context.evaluated_depsgraph_get())
    M = np.array(ev.matrix_world)
    d = ev.data
    if hasattr(d, "points") and hasattr(d, "curves"):
        P = np.array([p.position[:] for p in d.points])
    elif hasattr(d, "splines"):
        P = np.array([p.co[:3] for sp in d.splines for p in sp.points])
    else:
        return None
    return P @ M[:3, :3].T + M[:3, 3]

def measure(kinds_of):
    out = {}
    for o in bpy.context.scene.objects:
        kinds = kinds_of(o.name)
        if kinds is None:
            out[o.name] = type(o.data).__name__ if o.data else "Empty"
            continue
        worst = 0.0
        for f in frames:
            bpy.context.scene.frame_set(int(f))  # Blender frame f = the file's time f / fps
            P, w = points(o), want(kinds, f)
            if P is None or len(P) != len(w):
                worst = f"{0 if P is None else len(P)} points, expected {len(w)}"
                break
            worst = max(worst, float(1000 * np.linalg.norm(P - w, axis=1).max()))
        out[o.name] = {"type": type(o.data).__name__, "max_error_mm": worst}
    return out

res = {"blender": bpy.app.version_string}
reset()
bpy.ops.wm.usd_import(filepath=d + "/hair.usda")
res["usd"] = measure(lambda n: (n.lower(),) if n.lower() in ("captured", "densified", "interior") else None)
for label in ("abc_m_yup", "abc_cm_zup"):
    reset()
    bpy.ops.wm.alembic_import(filepath=d + f"/{label}.abc")
    res[label] = measure(lambda n: ("captured",) if n.startswith("guides") else
                         ("captured", "densified", "interior") if n.startswith("strands") else None)
    o = next(o for o in bpy.context.scene.objects if o.name.startswith("strands"))
    res[label]["attributes"] = sorted(a.name for a in o.data.attributes if a.name.startswith("groom_"))
reset()
bpy.ops.import_scene.gltf(filepath=d + "/hair.glb")
res["glb"] = {"objects": sorted({type(o.data).__name__ if o.data else "Empty" for o in bpy.context.scene.objects}),
              "materials": [m.name for m in bpy.data.materials],
              "images": [(i.name, list(i.size)) for i in bpy.data.images],
              "actions": [a.name for a in bpy.data.actions][:1]}
print("RESULT " + json.dumps(res))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--blender-python", required=True, help="an interpreter that can import bpy")
    ap.add_argument("--frames", type=int, default=24)
    args = ap.parse_args()

    from hairlab.config import HairConfig, StrandsConfig
    from hairlab.export import write_alembic, write_gltf, write_usd
    from hairlab.strands import build_cards, build_strands, head_center
    from hairlab.synth import SynthOptions, simulate, truth_points3d

    fps = 30.0
    cap = simulate(SynthOptions(frames=args.frames, size=(320, 180), cameras=2, seed=2))
    F, S, J, _ = cap.stripe_points.shape
    # the truth as if triangulated: every stripe measured
    pts = truth_points3d(cap).assign(reprojection_error=0.3, n_cameras=3, status="measured", cameras="a,b")
    hair = HairConfig(strands=list(cap.strand_names), stripe_colors=cap.stripe_colors, stripes_per_strand=J,
                      stripe_spacing=0.04)
    strands, _, roots = build_strands(pts, hair=hair, options=StrandsConfig(nodes=16, densify=1, layers=1),
                                      return_parts=True)
    centers = head_center(roots)
    with tempfile.TemporaryDirectory() as d:
        truth = {}
        order = {"captured": 0, "densified": 1, "interior": 2}
        for f in range(0, F, max(1, F // 4)):
            s = strands[strands.frame == f]
            s = s.assign(_k=s.kind.map(order)).sort_values(["_k", "strand", "node"])
            truth[f"all_{f}"] = s[["x", "y", "z"]].to_numpy()
            for kind in order:
                truth[f"{kind}_{f}"] = s[s.kind == kind][["x", "y", "z"]].to_numpy()
        np.savez(f"{d}/truth.npz", **truth)
        write_usd(f"{d}/hair.usda", strands, build_cards(strands, centers), fps=fps)
        write_alembic(f"{d}/abc_m_yup.abc", strands, fps=fps, centers=centers, units="m", up="y")
        write_alembic(f"{d}/abc_cm_zup.abc", strands, fps=fps, centers=centers)
        write_gltf(f"{d}/hair.glb", strands, centers, fps=fps)
        Path(f"{d}/worker.py").write_text(WORKER)
        r = subprocess.run([args.blender_python, f"{d}/worker.py", d, str(fps)], capture_output=True, text=True)
    line = next((ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        sys.exit(f"Blender's import failed:\n{r.stderr[-2000:]}")
    res = json.loads(line[7:])
    print(f"Blender {res.pop('blender')}: {S} captured strands, {strands.strand.nunique()} in all, {F} frames")
    for label, objs in res.items():
        for name, v in objs.items():
            print(f"  {label:<11} {name:<12} {v}")


if __name__ == "__main__":
    main()
