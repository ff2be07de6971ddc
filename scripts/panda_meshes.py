"""Regenerates assets/panda/meshes/ from the Panda's visual meshes in example-robot-data.

The upstream visual meshes (robots/panda_description/meshes/visual/*.dae, about 12 MB, from
Franka's franka_description, Apache-2.0) are split by colour into a light and a dark part
(Franka's white shell and grey joint caps), decimated (quadric) to about FACES triangles per
link, and written as binary STL, which MuJoCo reads directly (it does not read COLLADA):
``<mesh>_light.stl`` and ``<mesh>_dark.stl``. See assets/panda/README.md.

Not part of the package or the tests; run by hand with trimesh, pycollada and
fast-simplification installed (versions used: trimesh 5.2.5, pycollada 0.9.3,
fast-simplification 0.2.0)::

    python scripts/panda_meshes.py PATH/TO/panda_description/meshes/visual assets/panda/meshes
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

MESHES = ("link0", "link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand", "finger")
FACES = {"finger": 400, "hand": 2000}
"""Target triangles per mesh (default DEFAULT_FACES), shared between its parts by size."""
DEFAULT_FACES = 3000
SMALL = 150
"""Parts with fewer triangles are kept as they are."""


def convert(src: Path, dst: Path, name: str) -> dict[str, int]:
    scene = trimesh.load(src / f"{name}.dae", force="scene")
    parts: dict[str, list[trimesh.Trimesh]] = {"light": [], "dark": []}
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        mesh = scene.geometry[geom_name].copy()
        mesh.apply_transform(transform)
        color = np.asarray(mesh.visual.material.main_color[:3], dtype=float)
        # Franka's palette: white/light grey shell, dark grey (64) caps; the few coloured
        # faces (link6's LEDs) go with the shell.
        parts["dark" if color.max() < 128 else "light"].append(mesh)
    total = sum(len(m.faces) for ms in parts.values() for m in ms)
    budget = FACES.get(name, DEFAULT_FACES)
    counts = {}
    for part, meshes in parts.items():
        if not meshes:
            continue
        mesh = trimesh.util.concatenate(meshes)
        mesh.merge_vertices()
        target = max(SMALL, int(budget * len(mesh.faces) / total))
        if len(mesh.faces) > target:
            mesh = mesh.simplify_quadric_decimation(face_count=target)
        mesh.export(dst / f"{name}_{part}.stl", file_type="stl")
        counts[part] = len(mesh.faces)
    return counts


def main(argv: list[str]) -> int:
    src, dst = Path(argv[1]), Path(argv[2])
    dst.mkdir(parents=True, exist_ok=True)
    for name in MESHES:
        print(name, convert(src, dst, name))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
