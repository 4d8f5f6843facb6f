#!/usr/bin/env python3
"""Re-encode every triangle primitive of a GLB with Google's Draco (DracoPy, PyPI), as
KHR_draco_mesh_compression, the way Cesium / 3D Tiles pipelines serve photogrammetry.

    draco_glb.py SRC.glb DST.glb [--position-bits 14] [--uv-bits 12|0] [--level 7]
                 [--bad-variants DIR]

--uv-bits 0 keeps texture coordinates as lossless floats. Images and materials are kept;
POSITION and TEXCOORD_0 go into the Draco stream, other attributes are dropped. The unique ids
written into the extension are read back from the stream (DracoPy numbers attributes in its own
order, not position first). --bad-variants writes malformed copies for the reader's error tests:
cut.glb (the Draco buffer view cut in half), badid.glb (an attribute id the stream lacks),
noise.glb (the stream's second half overwritten). Prints the triangle count and the bytes.
"""
import argparse
import json
import os
import struct

import DracoPy
import numpy as np

DTYPE = {5126: "<f4", 5125: "<u4", 5123: "<u2", 5121: "u1"}
NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
DRACO_POSITION, DRACO_TEX_COORD = 0, 3


def read_glb(path):
    data = open(path, "rb").read()
    magic, _, total = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF", path
    off, chunks = 12, {}
    while off < total:
        n, kind = struct.unpack_from("<II", data, off)
        chunks[kind] = data[off + 8 : off + 8 + n]
        off += 8 + n
    return json.loads(chunks[0x4E4F534A]), chunks.get(0x004E4942, b"")


def read_accessor(doc, binary, i):
    """Accessor i of a GLB as a (count, components) array (tightly packed views only)."""
    acc = doc["accessors"][i]
    view = doc["bufferViews"][acc["bufferView"]]
    dt, n = np.dtype(DTYPE[acc["componentType"]]), NCOMP[acc["type"]]
    stride = view.get("byteStride", 0) or dt.itemsize * n
    assert stride == dt.itemsize * n, "interleaved accessors are not handled here"
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(binary, dt, acc["count"] * n, start).reshape(acc["count"], n)


def write_glb(path, doc, binary):
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    binary = bytes(binary) + b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    with open(path, "wb") as f:
        f.write(struct.pack("<4sII", b"glTF", 2, total))
        f.write(struct.pack("<II", len(js), 0x4E4F534A) + js)
        f.write(struct.pack("<II", len(binary), 0x004E4942) + binary)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--position-bits", type=int, default=14)
    ap.add_argument("--uv-bits", type=int, default=12)
    ap.add_argument("--level", type=int, default=7)
    ap.add_argument("--bad-variants")
    a = ap.parse_args()
    doc, src_bin = read_glb(a.src)

    def read(i):
        return read_accessor(doc, src_bin, i)

    out, views, accessors = bytearray(), [], []

    def add_view(b):
        out.extend(b"\0" * (-len(out) % 4))
        views.append({"buffer": 0, "byteOffset": len(out), "byteLength": len(b)})
        out.extend(b)
        return len(views) - 1

    for im in doc.get("images", []):
        if "bufferView" in im:
            v = doc["bufferViews"][im["bufferView"]]
            o = v.get("byteOffset", 0)
            im["bufferView"] = add_view(src_bin[o : o + v["byteLength"]])
    faces_total, draco_views = 0, []
    for mesh in doc["meshes"]:
        for p in mesh["primitives"]:
            assert p.get("mode", 4) == 4, "triangle lists only"
            at = p["attributes"]
            pos = read(at["POSITION"]).astype(np.float64)
            uv = read(at["TEXCOORD_0"]).astype(np.float64) if "TEXCOORD_0" in at else None
            if "indices" in p:
                faces = read(p["indices"]).reshape(-1, 3).astype(np.uint32)
            else:
                faces = np.arange(len(pos), dtype=np.uint32).reshape(-1, 3)
            stream = DracoPy.encode(
                pos,
                faces,
                quantization_bits=a.position_bits,
                compression_level=a.level,
                tex_coord=uv,
                tex_coord_quantization_bits=a.uv_bits or None,
            )
            dec = DracoPy.decode(stream)
            ids = {att["attribute_type"]: att["unique_id"] for att in dec.attributes}
            n = len(dec.points)
            lo, hi = dec.points.min(axis=0), dec.points.max(axis=0)
            accessors.append({"componentType": 5126, "count": n, "type": "VEC3", "min": lo.tolist(), "max": hi.tolist()})
            new_at, ext = {"POSITION": len(accessors) - 1}, {"POSITION": ids[DRACO_POSITION]}
            if uv is not None:
                accessors.append({"componentType": 5126, "count": n, "type": "VEC2"})
                new_at["TEXCOORD_0"] = len(accessors) - 1
                ext["TEXCOORD_0"] = ids[DRACO_TEX_COORD]
            accessors.append({"componentType": 5125, "count": 3 * len(dec.faces), "type": "SCALAR"})
            p["indices"] = len(accessors) - 1
            p["attributes"] = new_at
            view = add_view(stream)
            draco_views.append(view)
            p["extensions"] = {"KHR_draco_mesh_compression": {"bufferView": view, "attributes": ext}}
            faces_total += len(dec.faces)
    doc["accessors"], doc["bufferViews"] = accessors, views
    doc["buffers"] = [{"byteLength": len(out)}]
    for key in ("extensionsUsed", "extensionsRequired"):
        doc[key] = sorted(set(doc.get(key, [])) | {"KHR_draco_mesh_compression"})
    write_glb(a.dst, doc, out)
    print(faces_total, os.path.getsize(a.dst))

    if a.bad_variants:
        d = a.bad_variants
        first = draco_views[0]
        cut = json.loads(json.dumps(doc))
        cut["bufferViews"][first]["byteLength"] //= 2
        write_glb(os.path.join(d, "cut.glb"), cut, out)
        bad = json.loads(json.dumps(doc))
        bad["meshes"][0]["primitives"][0]["extensions"]["KHR_draco_mesh_compression"]["attributes"]["POSITION"] = 99
        write_glb(os.path.join(d, "badid.glb"), bad, out)
        noisy = bytearray(out)
        v = views[first]
        half = v["byteOffset"] + v["byteLength"] // 2
        rng = np.random.default_rng(5)
        noisy[half : v["byteOffset"] + v["byteLength"]] = rng.integers(0, 256, v["byteOffset"] + v["byteLength"] - half, dtype=np.uint8).tobytes()
        write_glb(os.path.join(d, "noise.glb"), doc, noisy)


if __name__ == "__main__":
    main()
