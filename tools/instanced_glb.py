#!/usr/bin/env python3
"""Instanced copies of a GLB, the two ways 3D Tiles serve them, each beside its flattened
reference, for the instancing reference test (tests/gltf_reference.rs).

    instanced_glb.py SRC.glb OUTDIR

Writes into OUTDIR:
  tiles/tileset.json + tiles/town.cmpt   a composite of two Instanced 3D Models (i3dm) of SRC:
        A embeds the GLB: float POSITION, NORMAL_UP / NORMAL_RIGHT, SCALE, an RTC_CENTER;
        B names tiles/town.glb by URI: POSITION_QUANTIZED in a quantized volume, the frames
        oct-encoded (NORMAL_UP_OCT32P / NORMAL_RIGHT_OCT32P). The tile has a transform, and
        A's first instance undoes it and its RTC_CENTER, so that copy is SRC where it was.
  flat_tiles.glb   the same copies as plain glTF: one root node per instance whose matrix is
        the i3dm order written out (Z-up -> Y-up · tile · RTC · instance · Y-up -> Z-up).
  gpu.glb          SRC with EXT_mesh_gpu_instancing (TRANSLATION, ROTATION, SCALE) on every
        node that draws a mesh.
  flat_gpu.glb     SRC with each such mesh moved into one child node per instance (matrix T·R·S).

Prints one JSON object: for each case the instance placements as 4x4 row-major matrices in the
map's Z-up frame (the uniform scale included), for the test to move its cameras with.

Oct encoding and decoding follow CesiumJS's AttributeCompression (written here from the
formulas; the reader's own code is in Rust). Scales are uniform, so a placed copy seen from a
camera moved with it renders as SRC does, its depth scaled.
"""
import json
import os
import shutil
import struct
import sys

import numpy as np

from draco_glb import read_glb, write_glb

Y2Z = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], float)
Z2Y = np.linalg.inv(Y2Z)


def rot_z(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], float)


def rot_axis(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    t = np.radians(deg)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k


def hom(r, t, s=1.0):
    m = np.eye(4)
    m[:3, :3] = r * s
    m[:3, 3] = t
    return m


def oct_encode(v):
    """A unit vector to two u16 (CesiumJS octEncodeInRange, range 65535)."""
    v = np.asarray(v, float)
    x, y = v[:2] / np.abs(v).sum()
    if v[2] < 0:
        x, y = (1 - abs(y)) * (1 if x >= 0 else -1), (1 - abs(x)) * (1 if y >= 0 else -1)
    return [int(round((c * 0.5 + 0.5) * 65535)) for c in (x, y)]


def oct_decode(e):
    x, y = [c / 65535 * 2 - 1 for c in e]
    z = 1 - (abs(x) + abs(y))
    if z < 0:
        x, y = (1 - abs(y)) * (-1 if x < 0 else 1), (1 - abs(x)) * (-1 if y < 0 else 1)
    v = np.array([x, y, z])
    return v / np.linalg.norm(v)


def frame(right, up):
    """The rotation an i3dm frame gives (the format asks for orthonormal vectors; a reader makes
    them so): up normalised, right made square to it, forward = right x up."""
    u = up / np.linalg.norm(up)
    r = right - u * (right @ u)
    r /= np.linalg.norm(r)
    return np.column_stack([r, u, np.cross(r, u)])


def padded(b, at, fill=b" "):
    return b + fill * (-(at + len(b)) % 8)


def i3dm(ft, ft_bin, gltf_format, gltf):
    j = padded(json.dumps(ft).encode(), 32)
    ft_bin = padded(ft_bin, 0, b"\0")
    body = padded(gltf, 0, b" " if gltf_format == 0 else b"\0")
    total = 32 + len(j) + len(ft_bin) + len(body)
    head = struct.pack("<4s7I", b"i3dm", 1, total, len(j), len(ft_bin), 0, 0, gltf_format)
    return head + j + ft_bin + body


def cmpt(tiles):
    total = 16 + sum(len(t) for t in tiles)
    return struct.pack("<4s3I", b"cmpt", 1, total, len(tiles)) + b"".join(tiles)


def scene_roots(doc):
    return list(doc["scenes"][doc.get("scene", 0)]["nodes"])


def with_root_copies(doc, mats):
    """doc whose scene is one new root node per matrix, each over its own copy of the node tree."""
    d = json.loads(json.dumps(doc))
    src_nodes = doc["nodes"]

    def copy(i):
        n = json.loads(json.dumps(src_nodes[i]))
        n["children"] = [copy(c) for c in src_nodes[i].get("children", [])]
        d["nodes"].append(n)
        return len(d["nodes"]) - 1

    new = []
    for m in mats:
        kids = [copy(r) for r in scene_roots(doc)]
        d["nodes"].append({"matrix": [float(v) for v in np.asarray(m).T.reshape(-1)], "children": kids})
        new.append(len(d["nodes"]) - 1)
    d["scenes"][d.get("scene", 0)]["nodes"] = new
    return d


def quat_matrix(x, y, z, w):
    """The rotation of the unit quaternion (x, y, z, w), glTF's order."""
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def node_local(node):
    if "matrix" in node:
        return np.array(node["matrix"], float).reshape(4, 4).T
    m = np.eye(4)
    if "translation" in node:
        m[:3, 3] = node["translation"]
    if "rotation" in node:
        m[:3, :3] = quat_matrix(*node["rotation"])
    if "scale" in node:
        m[:3, :3] = m[:3, :3] @ np.diag(node["scale"])
    return m


def mesh_node_worlds(doc):
    out = {}

    def walk(i, parent):
        w = parent @ node_local(doc["nodes"][i])
        if "mesh" in doc["nodes"][i]:
            out[i] = w
        for c in doc["nodes"][i].get("children", []):
            walk(c, w)

    for r in scene_roots(doc):
        walk(r, np.eye(4))
    return out


def main():
    src, outdir = sys.argv[1], sys.argv[2]
    doc, binary = read_glb(src)
    src_bytes = open(src, "rb").read()
    os.makedirs(os.path.join(outdir, "tiles"), exist_ok=True)

    # Where the town stands (map frame, Z-up): the copies turn about its centre.
    worlds = mesh_node_worlds(doc)
    lo = np.full(3, np.inf)
    hi = -lo
    for i, w in worlds.items():
        for p in doc["meshes"][doc["nodes"][i]["mesh"]]["primitives"]:
            a = doc["accessors"][p["attributes"]["POSITION"]]
            for c in (np.array(a["min"]), np.array(a["max"])):
                q = (Y2Z @ w @ np.append(c, 1))[:3]
                lo, hi = np.minimum(lo, q), np.maximum(hi, q)
    centre = (lo + hi) / 2

    # ---- 3D Tiles: tile transform, RTC_CENTER, two i3dm in a composite ----
    tile = hom(rot_z(30.0), [250.0, -120.0, 15.0])
    rtc = np.array([40.0, 25.0, 3.0])
    # Per instance (tile space, after RTC): rotation, scale, and the map point the town's centre goes to.
    # Copies below the town (a phone prior stands on the topmost surface, and cameras looking
    # out from the town see none of them).
    up_shift = np.array([0.0, 0.0, -2000.0])
    a_wanted = [
        (np.eye(3), 1.0, centre),
        (rot_z(90.0), 1.0, centre + up_shift),
        (rot_axis([1, 1, 0], 20.0) @ rot_z(-45.0), 0.5, centre + 2 * up_shift),
    ]
    b_wanted = [(rot_z(180.0), 1.0, centre + 3 * up_shift), (rot_axis([0, 1, 0], 10.0), 2.0, centre + 4 * up_shift)]

    def instance(r_map, s, dest):
        """The instance (tile space) that puts the town's centre at `dest` turned by r_map."""
        inv = np.linalg.inv(tile @ hom(np.eye(3), rtc))
        want = hom(np.eye(3), dest) @ hom(r_map, [0, 0, 0], s) @ hom(np.eye(3), -centre)
        m = inv @ want
        r = m[:3, :3] / s
        return r, s, m[:3, 3]

    placements = {"tiles": [], "gpu": []}
    flat_tiles = []
    # A: float positions and frames.
    a = [instance(*w) for w in a_wanted]
    pos = np.array([x[2] for x in a], np.float32)
    up = np.array([x[0][:, 1] for x in a], np.float32)
    right = np.array([x[0][:, 0] for x in a], np.float32)
    scale = np.array([x[1] for x in a], np.float32)
    ft_bin = pos.tobytes() + up.tobytes() + right.tobytes() + scale.tobytes()
    n = len(a)
    ft = {"INSTANCES_LENGTH": n, "RTC_CENTER": list(rtc), "POSITION": {"byteOffset": 0},
          "NORMAL_UP": {"byteOffset": 12 * n}, "NORMAL_RIGHT": {"byteOffset": 24 * n}, "SCALE": {"byteOffset": 36 * n}}
    tile_a = i3dm(ft, ft_bin, 1, src_bytes)
    for k in range(n):
        # What the reader gets: the f32 values, made a rotation.
        rot = frame(right[k].astype(float), up[k].astype(float))
        inst = hom(rot, pos[k].astype(float), float(scale[k]))
        flat_tiles.append(tile @ hom(np.eye(3), rtc) @ inst)

    # B: quantized positions in a volume, oct-encoded frames, the glTF by URI.
    b = [instance(*w) for w in b_wanted]
    bp = np.array([x[2] for x in b])
    q_off = np.floor(bp.min(0)) - 1.0
    q_scale = np.ceil(bp.max(0) - q_off) + 1.0
    q_off32, q_scale32 = q_off.astype(np.float32), q_scale.astype(np.float32)
    qpos = np.round((bp - q_off32) / q_scale32 * 65535).astype(np.uint16)
    up_e = np.array([oct_encode(x[0][:, 1]) for x in b], np.uint16)
    right_e = np.array([oct_encode(x[0][:, 0]) for x in b], np.uint16)
    bscale = np.array([x[1] for x in b], np.float32)
    nb = len(b)
    ft_bin = qpos.tobytes() + up_e.tobytes() + right_e.tobytes()
    ft_bin += b"\0" * (-len(ft_bin) % 4) + bscale.tobytes()
    scale_at = (len(qpos.tobytes()) + len(up_e.tobytes()) + len(right_e.tobytes()) + 3) // 4 * 4
    ft = {"INSTANCES_LENGTH": nb, "RTC_CENTER": list(rtc), "QUANTIZED_VOLUME_OFFSET": [float(v) for v in q_off32],
          "QUANTIZED_VOLUME_SCALE": [float(v) for v in q_scale32], "POSITION_QUANTIZED": {"byteOffset": 0},
          "NORMAL_UP_OCT32P": {"byteOffset": 6 * nb}, "NORMAL_RIGHT_OCT32P": {"byteOffset": 10 * nb},
          "SCALE": {"byteOffset": scale_at}}
    shutil.copyfile(src, os.path.join(outdir, "tiles", "town model.glb"))
    tile_b = i3dm(ft, ft_bin, 0, b"town%20model.glb")
    for k in range(nb):
        p = qpos[k].astype(float) * q_scale32.astype(float) / 65535.0 + q_off32.astype(float)
        rot = frame(oct_decode(right_e[k]), oct_decode(up_e[k]))
        flat_tiles.append(tile @ hom(np.eye(3), rtc) @ hom(rot, p, float(bscale[k])))

    open(os.path.join(outdir, "tiles", "town.cmpt"), "wb").write(cmpt([tile_a, tile_b]))
    tileset = {"asset": {"version": "1.0"}, "geometricError": 0,
               "root": {"transform": list(tile.T.reshape(-1)), "geometricError": 0, "refine": "ADD",
                        "boundingVolume": {"sphere": [0, 0, 0, 20000]}, "content": {"uri": "town.cmpt"}}}
    json.dump(tileset, open(os.path.join(outdir, "tiles", "tileset.json"), "w"))
    write_glb(os.path.join(outdir, "flat_tiles.glb"), with_root_copies(doc, [Z2Y @ m @ Y2Z for m in flat_tiles]), binary)
    placements["tiles"] = [m.tolist() for m in flat_tiles]

    # ---- EXT_mesh_gpu_instancing on every mesh node ----
    ws = list(worlds.values())
    assert all(np.allclose(w, ws[0]) for w in ws), "mesh nodes with different transforms"
    w = ws[0]
    # Placements in the map frame (about the town's centre, copies 3 and 6 km down), as instances
    # in the nodes' frame: A⁻¹ · placement · A with A = (Y-up -> Z-up) · the nodes' transform.
    to_map = Y2Z @ w
    gpu = [(np.eye(3), 1.0, 0.0), (rot_z(75.0), 1.0, -3000.0), (rot_axis([1, 0, 1], 15.0), 1.5, -6000.0)]
    trs = []
    for r, s, up_m in gpu:
        place = hom(np.eye(3), centre + [0, 0, up_m]) @ hom(r, [0, 0, 0], s) @ hom(np.eye(3), -centre)
        trs.append(np.linalg.inv(to_map) @ place @ to_map)
    t = np.array([m[:3, 3] for m in trs], np.float32)
    quats = []
    for m in trs:
        r = m[:3, :3] / np.cbrt(np.linalg.det(m[:3, :3]))
        wq = np.sqrt(max(0.0, 1 + np.trace(r))) / 2
        if wq > 1e-6:
            qv = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (4 * wq)
        else:
            raise SystemExit("a half turn: pick another test rotation")
        quats.append([*qv, wq])
    quats = np.array(quats, np.float32)
    scales = np.array([[np.cbrt(np.linalg.det(m[:3, :3]))] * 3 for m in trs], np.float32)
    gdoc = json.loads(json.dumps(doc))
    gbin = bytearray(binary)
    acc_ids = []
    for arr, kind in [(t, "VEC3"), (quats, "VEC4"), (scales, "VEC3")]:
        gbin.extend(b"\0" * (-len(gbin) % 4))
        gdoc["bufferViews"].append({"buffer": 0, "byteOffset": len(gbin), "byteLength": arr.nbytes})
        gbin.extend(arr.tobytes())
        gdoc["accessors"].append({"bufferView": len(gdoc["bufferViews"]) - 1, "componentType": 5126,
                                  "count": len(arr), "type": kind})
        acc_ids.append(len(gdoc["accessors"]) - 1)
    gdoc["buffers"][0]["byteLength"] = len(gbin)
    fdoc = json.loads(json.dumps(doc))
    for i in worlds:
        gdoc["nodes"][i].setdefault("extensions", {})["EXT_mesh_gpu_instancing"] = {
            "attributes": {"TRANSLATION": acc_ids[0], "ROTATION": acc_ids[1], "SCALE": acc_ids[2]}}
        mesh = fdoc["nodes"][i].pop("mesh")
        kids = []
        for k in range(len(trs)):
            # What the reader gets from the f32 accessors: T · R(q) · S.
            r = quat_matrix(*(quats[k].astype(float) / np.linalg.norm(quats[k].astype(float))))
            m = np.eye(4)
            m[:3, :3] = r @ np.diag(scales[k].astype(float))
            m[:3, 3] = t[k]
            fdoc["nodes"].append({"mesh": mesh, "matrix": list(m.T.reshape(-1))})
            kids.append(len(fdoc["nodes"]) - 1)
            if i == next(iter(worlds)):
                placements["gpu"].append((to_map @ m @ np.linalg.inv(to_map)).tolist())
        fdoc["nodes"][i]["children"] = kids + fdoc["nodes"][i].get("children", [])
    gdoc.setdefault("extensionsUsed", []).append("EXT_mesh_gpu_instancing")
    gdoc.setdefault("extensionsRequired", []).append("EXT_mesh_gpu_instancing")
    write_glb(os.path.join(outdir, "gpu.glb"), gdoc, gbin)
    write_glb(os.path.join(outdir, "flat_gpu.glb"), fdoc, binary)
    print(json.dumps(placements))


if __name__ == "__main__":
    main()
