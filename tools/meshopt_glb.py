#!/usr/bin/env python3
"""Re-encode the geometry of a GLB with meshoptimizer's codecs (PyPI `meshoptimizer`, the
reference C++ library), as EXT_meshopt_compression, the way gltfpack ships meshes.

    meshopt_glb.py SRC.glb DST.glb [--index-version 1] [--bad-variants DIR]

Every accessor of a triangle primitive (float attributes, u16/u32 indices) gets a buffer view on a
fallback buffer (no data, `"fallback": true`) whose extension points at its compressed bytes in
the GLB's binary chunk: attributes in mode ATTRIBUTES, indices in mode TRIANGLES. Images are
kept. --bad-variants writes cut.glb (a compressed view cut short), claim.glb (a count of 10⁹),
filter.glb (an OCTAHEDRAL filter on an attribute that is read) and indices.glb (mode INDICES).
Prints the primitive count and the geometry's bytes before and after.
"""
import argparse
import json
import os
import sys

import meshoptimizer
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from draco_glb import read_accessor, read_glb, write_glb  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--bad-variants")
    ap.add_argument("--index-version", type=int, default=1, help="index codec version (0 or 1)")
    a = ap.parse_args()
    meshoptimizer.encode_index_version(a.index_version)
    doc, src_bin = read_glb(a.src)

    def read(i):
        return read_accessor(doc, src_bin, i)

    out, views = bytearray(), []
    fallback_len = 0

    def add(b):
        out.extend(b"\0" * (-len(out) % 4))
        off = len(out)
        out.extend(b)
        return off

    for im in doc.get("images", []):
        v = doc["bufferViews"][im["bufferView"]]
        o = v.get("byteOffset", 0)
        off = add(src_bin[o : o + v["byteLength"]])
        views.append({"buffer": 0, "byteOffset": off, "byteLength": v["byteLength"]})
        im["bufferView"] = len(views) - 1
    before = after = prims = 0
    done = {}
    for mesh in doc["meshes"]:
        for p in mesh["primitives"]:
            assert p.get("mode", 4) == 4, "triangle lists only"
            prims += 1
            acc_ids = list(p["attributes"].values()) + ([p["indices"]] if "indices" in p else [])
            for ai in acc_ids:
                if ai in done:
                    continue
                done[ai] = True
                acc = doc["accessors"][ai]
                data = read(ai)
                is_index = "indices" in p and ai == p["indices"]
                if is_index:
                    idx = data.reshape(-1).astype(np.uint32)
                    stride = 4 if acc["componentType"] == 5125 else 2
                    stream = meshoptimizer.encode_index_buffer(idx, len(idx), int(idx.max()) + 1)
                    mode, raw = "TRIANGLES", idx.astype(np.uint32 if stride == 4 else np.uint16).tobytes()
                else:
                    assert acc["componentType"] == 5126, "float attributes only"
                    stride = data.shape[1] * 4
                    assert stride % 4 == 0
                    stream = meshoptimizer.encode_vertex_buffer(np.ascontiguousarray(data), len(data), stride)
                    mode, raw = "ATTRIBUTES", data.tobytes()
                before += len(raw)
                after += len(stream)
                off = add(bytes(stream))
                fallback_len += (-fallback_len) % 4
                view = {"buffer": 1, "byteOffset": fallback_len, "byteLength": len(raw),
                        "extensions": {"EXT_meshopt_compression": {
                            "buffer": 0, "byteOffset": off, "byteLength": len(stream),
                            "byteStride": stride, "count": acc["count"], "mode": mode}}}
                if not is_index:
                    view["byteStride"] = stride
                fallback_len += len(raw)
                views.append(view)
                acc["bufferView"] = len(views) - 1
                acc.pop("byteOffset", None)
    doc["bufferViews"] = views
    doc["buffers"] = [{"byteLength": len(out)},
                      {"byteLength": fallback_len, "extensions": {"EXT_meshopt_compression": {"fallback": True}}}]
    for key in ("extensionsUsed", "extensionsRequired"):
        doc[key] = sorted(set(doc.get(key, [])) | {"EXT_meshopt_compression"})
    write_glb(a.dst, doc, out)
    print(prims, before, after)

    if a.bad_variants:
        d = a.bad_variants
        first = next(i for i, v in enumerate(views) if "extensions" in v)
        cut = json.loads(json.dumps(doc))
        cut["bufferViews"][first]["extensions"]["EXT_meshopt_compression"]["byteLength"] //= 2
        write_glb(os.path.join(d, "cut.glb"), cut, out)
        claim = json.loads(json.dumps(doc))
        claim["bufferViews"][first]["extensions"]["EXT_meshopt_compression"]["count"] = 10**9
        write_glb(os.path.join(d, "claim.glb"), claim, out)
        filt = json.loads(json.dumps(doc))
        filt["bufferViews"][first]["extensions"]["EXT_meshopt_compression"]["filter"] = "OCTAHEDRAL"
        write_glb(os.path.join(d, "filter.glb"), filt, out)
        seq = json.loads(json.dumps(doc))
        tri = next(i for i, v in enumerate(views) if v.get("extensions", {}).get("EXT_meshopt_compression", {}).get("mode") == "TRIANGLES")
        seq["bufferViews"][tri]["extensions"]["EXT_meshopt_compression"]["mode"] = "INDICES"
        write_glb(os.path.join(d, "indices.glb"), seq, out)


if __name__ == "__main__":
    main()
