"""Write ``serlfd_cli/envs/assets/panda_light/``: the Panda's arm meshes with a tenth of their faces.

Recorded frames come from pybullet's TinyRenderer, whose cost is the triangles it draws: the
visual meshes of ``franka_panda`` (``pybullet_data``) hold about 102,000, 94% of them in
``link1``-``link6``. Those six are decimated here to ``KEEP`` of their faces, each material on its
own (pybullet colours a mesh by its materials' colours and by the texture ``colors.png`` that most
of them name: the arm's dark caps are a material), and every kept vertex takes the texture
coordinate of the nearest original vertex of its material. The hand and the fingers, close to
the camera and with the finest details, stay as they are. Only what is drawn changes:
``PandaRobot`` loads the same URDF with the same collision meshes, so the physics is the same bit
for bit (``tests/test_robot_envs.py`` checks it).

Quadric-error decimation by ``fast-simplification`` (pip: ``fast-simplification``, only needed
to rerun this script):

    pip install fast-simplification && python scripts/light_panda_meshes.py
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pybullet_data

KEEP = 0.1  # the share of each material's faces that is kept
LINKS = [f"link{i}" for i in range(1, 7)]
SOURCE = Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes" / "visual"
OUT = Path(__file__).resolve().parents[1] / "serlfd_cli" / "envs" / "assets" / "panda_light"


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray, dict, str | None]:
    """Positions, texture coordinates (plus a (0, 0) for corners without one), and per material
    its triangles as (position indices, texture indices); polygons are fanned into triangles."""
    v, vt, sections, mtllib, material = [], [], {}, None, None
    for line in path.read_text().splitlines():
        t = line.split()
        if not t:
            continue
        if t[0] == "v":
            v.append([float(x) for x in t[1:4]])
        elif t[0] == "vt":
            vt.append([float(x) for x in t[1:3]])
        elif t[0] == "mtllib":
            mtllib = t[1]
        elif t[0] == "usemtl":
            material = t[1]
        elif t[0] == "f":
            corners = [c.split("/") for c in t[1:]]
            vi = [int(c[0]) - 1 for c in corners]
            ti = [int(c[1]) - 1 if len(c) > 1 and c[1] else -1 for c in corners]
            tris, uvs = sections.setdefault(material, ([], []))
            for k in range(1, len(vi) - 1):
                tris.append((vi[0], vi[k], vi[k + 1]))
                uvs.append((ti[0], ti[k], ti[k + 1]))
    return np.array(v, np.float32), np.array([*vt, [0.0, 0.0]]), sections, mtllib


def _row(kind: str, values, digits: int) -> str:
    return " ".join([kind, *(f"{float(x):.{digits}f}" for x in values)])


def vertex_normals(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    normals = np.zeros(points.shape)
    face = np.cross(
        points[tris[:, 1]] - points[tris[:, 0]], points[tris[:, 2]] - points[tris[:, 0]]
    )
    for k in range(3):
        np.add.at(normals, tris[:, k], face)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def decimate(path: Path, out: Path) -> tuple[int, int]:
    import fast_simplification

    v, vt, sections, mtllib = read_obj(path)
    lines = [f"# {path.name} of pybullet_data's franka_panda, decimated by {Path(__file__).name}"]
    lines += [f"mtllib {mtllib}"] if mtllib else []
    base = faces_in = faces_out = 0
    for material, (tris, uvs) in sections.items():
        tris, uvs = np.array(tris), np.array(uvs)
        used, inverse = np.unique(tris, return_inverse=True)
        points, local = v[used], inverse.reshape(-1, 3).astype(np.int32)
        uv_of = np.zeros((len(points), 2))
        uv_of[local.ravel()] = vt[uvs.ravel()]
        kept, kept_tris = points, local
        if len(local) > 30:
            kept, kept_tris = fast_simplification.simplify(points, local, target_reduction=1 - KEEP)
        if len(kept_tris) == 0:
            continue
        nearest = np.array([((points - p) ** 2).sum(1).argmin() for p in kept])
        if material:
            lines.append(f"usemtl {material}")
        lines += [_row("v", p, 5) for p in kept]
        lines += [_row("vt", q, 4) for q in uv_of[nearest]]
        lines += [_row("vn", q, 3) for q in vertex_normals(kept, kept_tris)]
        lines += [
            " ".join(["f"] + [f"{i + base + 1}/{i + base + 1}/{i + base + 1}" for i in tri])
            for tri in kept_tris
        ]
        base += len(kept)
        faces_in += len(tris)
        faces_out += len(kept_tris)
    out.write_text("\n".join(lines) + "\n")
    if mtllib:
        shutil.copy(path.parent / mtllib, out.parent / mtllib)
    return faces_in, faces_out


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for link in LINKS:
        faces_in, faces_out = decimate(SOURCE / f"{link}.obj", OUT / f"{link}.obj")
        print(f"{link}: {faces_in} -> {faces_out} faces")
    shutil.copy(SOURCE / "colors.png", OUT / "colors.png")  # the texture the materials name


if __name__ == "__main__":
    main()
