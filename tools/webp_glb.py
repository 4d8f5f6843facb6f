#!/usr/bin/env python3
"""Re-encode every image of a GLB as WebP with Pillow (libwebp), as EXT_texture_webp, the way
gltfpack and web pipelines ship textures.

    webp_glb.py SRC.glb DST.glb [--quality 90 | --lossless] [--keep-fallback]

Without --keep-fallback each image's bytes are replaced by the WebP (same image index), textures
name it only through {"extensions": {"EXT_texture_webp": {"source": i}}} and the extension is
required; with it, the WebP images are added and the PNG/JPEG stay as the textures' fallback
"source". Prints the image count and the images' bytes before and after.
"""
import argparse
import io
import os
import sys

from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from draco_glb import read_glb, write_glb  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--quality", type=int, default=90)
    ap.add_argument("--lossless", action="store_true")
    ap.add_argument("--keep-fallback", action="store_true")
    a = ap.parse_args()
    doc, src_bin = read_glb(a.src)
    images = doc.get("images", [])

    def view_bytes(i):
        v = doc["bufferViews"][i]
        o = v.get("byteOffset", 0)
        return src_bin[o : o + v["byteLength"]]

    def webp(raw):
        buf = io.BytesIO()
        pic = Image.open(io.BytesIO(raw)).convert("RGB")
        if a.lossless:
            pic.save(buf, "WEBP", lossless=True)
        else:
            pic.save(buf, "WEBP", quality=a.quality)
        return buf.getvalue()

    encoded = {im["bufferView"]: webp(view_bytes(im["bufferView"])) for im in images}
    before = sum(len(view_bytes(v)) for v in encoded)
    after = sum(len(b) for b in encoded.values())
    out, views = bytearray(), []

    def add_view(b, like=None):
        out.extend(b"\0" * (-len(out) % 4))
        v = {"buffer": 0, "byteOffset": len(out), "byteLength": len(b)}
        for k in ("byteStride", "target"):
            if like and k in like:
                v[k] = like[k]
        views.append(v)
        out.extend(b)
        return len(views) - 1

    # Views keep their indices (accessors and images refer to them).
    for i, v in enumerate(doc["bufferViews"]):
        replace = i in encoded and not a.keep_fallback
        add_view(encoded[i] if replace else view_bytes(i), v)
    n = len(images)
    for i in range(n):
        im = images[i]
        if a.keep_fallback:
            images.append({"bufferView": add_view(encoded[im["bufferView"]]), "mimeType": "image/webp"})
        else:
            im["mimeType"] = "image/webp"
    for t in doc.get("textures", []):
        s = t["source"]
        t.setdefault("extensions", {})["EXT_texture_webp"] = {"source": n + s if a.keep_fallback else s}
        if not a.keep_fallback:
            del t["source"]
    doc["bufferViews"] = views
    doc["buffers"] = [{"byteLength": len(out)}]
    keys = ("extensionsUsed",) if a.keep_fallback else ("extensionsUsed", "extensionsRequired")
    for key in keys:
        doc[key] = sorted(set(doc.get(key, [])) | {"EXT_texture_webp"})
    write_glb(a.dst, doc, out)
    print(n, before, after)


if __name__ == "__main__":
    main()
