#!/usr/bin/env python3
"""Writes the malformed-input corpus in tests/malformed/ (read by tests/malformed_inputs.rs):
for every reader, truncated, wrong-typed, out-of-range, NaN/inf, duplicate-key, huge-count and
wrong-encoding files, plus the few valid support files they point at. Python 3 standard library
only; deterministic. Run from anywhere: python3 tests/malformed/make_corpus.py

Binary formats (PNG, TIFF, OpenEXR, GLB) are assembled byte by byte here so that each file is
wrong in exactly one stated way.
"""
import json
import os
import shutil
import struct
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))


def put(rel, data):
    path = os.path.join(HERE, rel)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    with open(path, "wb") as f:
        f.write(data)


def utf16(text):
    return b"\xff\xfe" + text.encode("utf-16-le")


# ---------------------------------------------------------------------------------------------
# shoot.toml

SHOOT = """[shoot]
name = "malformed"
fps = 24.0
first_frame = 1
last_frame = 4
reference_camera = "cam0"

[rig]
spec = "demo"

[[camera]]
name = "cam0"
model = "cameras/cam0.cameramodel"
plates = "plates/cam0/plate.%04d.png"
"""


def shoot():
    shutil.copy(os.path.join(REPO, "calib", "fixtures", "opencv5.cameramodel"),
                os.path.join(HERE, "shoot", "cameras", "cam0.cameramodel"))
    put("shoot/truncated.toml", SHOOT[: SHOOT.index("[rig]") + 4])
    put("shoot/wrong_type.toml", SHOOT.replace("fps = 24.0", 'fps = "24"'))
    put("shoot/out_of_range.toml", SHOOT.replace("last_frame = 4", "last_frame = -4"))
    put("shoot/nan.toml", SHOOT.replace("fps = 24.0", "fps = nan"))
    put("shoot/inf.toml", SHOOT.replace("fps = 24.0", "fps = inf"))
    put("shoot/duplicate_key.toml", SHOOT.replace("fps = 24.0", "fps = 24.0\nfps = 25.0"))
    put("shoot/huge_count.toml", SHOOT.replace("last_frame = 4", "last_frame = 9223372036854775807"))
    put("shoot/wrong_encoding.toml", utf16(SHOOT))
    put("shoot/not_utf8.toml", SHOOT.replace('"malformed"', '"malform\xe9"').encode("latin-1"))
    put("shoot/unknown_key.toml", SHOOT.replace("plates = ", "plates_srbg = \"x.%04d.png\"\nplates = "))
    put("shoot/missing_camera_file.toml", SHOOT.replace("cam0.cameramodel", "nope.cameramodel"))
    put("shoot/bad_camera_file.toml",
        SHOOT.replace("cameras/cam0.cameramodel", "../../../calib/tests/malformed/truncated.cameramodel"))
    put("shoot/bad_plate_pattern.toml", SHOOT.replace("plate.%04d.png", "plate.png"))


# ---------------------------------------------------------------------------------------------
# Tracks: Nuke .chan and matchmove.json

CHAN = "1 0.01 0.02 0.9 180 1.5 -2\n2 0.011 0.021 0.9 180.5 1.25 -2.5\n3 0.012 0.02 0.91 181 1 -3\n"
FRAME = {"frame": 1, "rotation_xyz_rad": [3.14, 0.01, -0.02], "translation_m": [0.01, 0.02, 0.9]}


def matchmove(frames, **top):
    return json.dumps(dict(fps=24.0, reference_camera="cam0", rig="demo", frames=frames, **top),
                      indent=1)


def frame(n, **kw):
    f = dict(FRAME, frame=n)
    f.update(kw)
    return f


def tracks():
    put("tracks/good.chan", CHAN)
    put("tracks/truncated.chan", CHAN[: CHAN.index("180.5") + 3])
    put("tracks/wrong_type.chan", CHAN.replace("0.021", "abc"))
    put("tracks/nan.chan", CHAN.replace("0.021", "nan"))
    put("tracks/inf.chan", CHAN.replace("0.021", "inf"))
    put("tracks/out_of_range.chan", CHAN.replace("0.021", "1e999"))
    put("tracks/duplicate_frame.chan", CHAN.replace("3 0.012", "2 0.012"))
    put("tracks/huge_frame.chan", CHAN.replace("3 0.012", "1e300 0.012"))
    put("tracks/wrong_encoding.chan", utf16(CHAN))
    put("tracks/empty.chan", "# no frames\n")
    good = matchmove([frame(1), frame(2), frame(3)])
    put("tracks/good.json", good)
    put("tracks/truncated.json", good[: len(good) // 2])
    put("tracks/wrong_type.json", matchmove([frame(1), frame(2, translation_m="0.9")]))
    put("tracks/nan.json", matchmove([frame(1), frame(2)]).replace("0.9", "NaN", 1))
    put("tracks/out_of_range.json", matchmove([frame(1), frame(2)]).replace("0.9", "1e999", 1))
    put("tracks/wrong_length.json", matchmove([frame(1), frame(2, rotation_xyz_rad=[1, 2])]))
    put("tracks/duplicate_key.json",
        matchmove([frame(1), frame(2)]).replace('"frame": 2,', '"frame": 2, "frame": 3,'))
    put("tracks/duplicate_frame.json", matchmove([frame(1), frame(1)]))
    put("tracks/huge_frame.json", matchmove([frame(1)]).replace('"frame": 1', '"frame": 1e300'))
    put("tracks/unknown_key.json", matchmove([frame(1), frame(2, ocluded=True)]))
    put("tracks/unknown_top_key.json", matchmove([frame(1)], fsp=25.0))
    put("tracks/wrong_encoding.json", utf16(good))
    put("tracks/no_frames.json", matchmove([]))


# ---------------------------------------------------------------------------------------------
# Rigs: rig.toml and OBJ

OBJ = "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0.1 0.1 0.01\nf 1 2 3\nf 2 4 3\n"
SHAPE = OBJ.replace("0.1 0.1 0.01", "0.1 0.1 0.02")
RIG = """name = "tiny"
scale = 1.0
neutral = "neutral.obj"

[jaw]
pivot = [0, -0.01, -0.05]
weights = [0, 0, 0.5, 1]

[[blendshape]]
name = "s"
obj = "shape.obj"
"""


def rigs():
    put("rig/support/neutral.obj", OBJ)
    put("rig/support/shape.obj", SHAPE)
    put("rig/support/fewer.obj", "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n")
    sup = lambda s: s.replace('"neutral.obj"', '"support/neutral.obj"').replace(
        '"shape.obj"', '"support/shape.obj"')
    r = sup(RIG)
    put("rig/good.toml", r)
    put("rig/truncated.toml", r[: r.index("[[blendshape]]") + 5])
    put("rig/wrong_type.toml", r.replace("scale = 1.0", 'scale = "1"'))
    put("rig/out_of_range.toml", r.replace("scale = 1.0", "scale = -1.0"))
    put("rig/nan.toml", r.replace("pivot = [0, -0.01, -0.05]", "pivot = [nan, -0.01, -0.05]"))
    put("rig/inf_weight.toml", r.replace("weights = [0, 0, 0.5, 1]", "weights = [0, 0, inf, 1]"))
    put("rig/duplicate_key.toml", r.replace("scale = 1.0", "scale = 1.0\nscale = 0.01"))
    put("rig/duplicate_shape.toml", r + '\n[[blendshape]]\nname = "s"\nobj = "support/shape.obj"\n')
    put("rig/wrong_count.toml", r.replace("weights = [0, 0, 0.5, 1]", "weights = [0, 0.5, 1]"))
    put("rig/unknown_key.toml", r.replace("[[blendshape]]\nname", "[[blendshape]]\nnmae = \"x\"\nname"))
    put("rig/wrong_encoding.toml", utf16(r))
    put("rig/missing_obj.toml", r.replace("support/shape.obj", "support/nope.obj"))
    put("rig/topology_mismatch.toml", r.replace("support/shape.obj", "support/fewer.obj"))
    # Plain OBJ meshes (facesolve render --rig MESH.obj).
    put("rig/obj_truncated.obj", OBJ[: OBJ.index("f 2 4") + 4])
    put("rig/obj_wrong_type.obj", OBJ.replace("v 0.1 0 0", "v 0.1 zero 0"))
    put("rig/obj_nan.obj", OBJ.replace("v 0.1 0 0", "v 0.1 nan 0"))
    put("rig/obj_inf.obj", OBJ.replace("v 0.1 0 0", "v 0.1 1e999 0"))
    put("rig/obj_index_out_of_range.obj", OBJ.replace("f 2 4 3", "f 2 4 99"))
    put("rig/obj_huge_index.obj", OBJ.replace("f 2 4 3", "f 2 4 99999999999999999999"))
    put("rig/obj_zero_index.obj", OBJ.replace("f 2 4 3", "f 2 4 0"))
    put("rig/obj_no_faces.obj", "v 0 0 0\nv 1 0 0\n")
    put("rig/obj_wrong_encoding.obj", utf16(OBJ))
    put("rig/obj_not_utf8.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n# \xe9t\xe9\nf 1 2 3\n")


# ---------------------------------------------------------------------------------------------
# glTF / GLB

def gltf_doc(count=3, index_max=2, positions=None, targets=True, uri=None, extra=None):
    pos = positions or [0, 0, 0, 0.1, 0, 0, 0, 0.1, 0]
    tgt = [0, 0, 0.01, 0, 0, 0, 0, 0, 0]
    idx = [0, 1, index_max]
    binary = struct.pack("<9f", *pos) + struct.pack("<9f", *tgt) + struct.pack("<3H", *idx) + b"\0\0"
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "face"}],
        "meshes": [{
            "name": "face",
            "primitives": [{
                "attributes": {"POSITION": 0},
                "indices": 2,
                **({"targets": [{"POSITION": 1}]} if targets else {}),
            }],
            "extras": {"targetNames": ["s"]},
        }],
        "buffers": [{"byteLength": len(binary), **({"uri": uri} if uri else {})}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 36},
            {"buffer": 0, "byteOffset": 36, "byteLength": 36},
            {"buffer": 0, "byteOffset": 72, "byteLength": 6},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": count, "type": "VEC3",
             "min": [0, 0, 0], "max": [0.1, 0.1, 0]},
            {"bufferView": 1, "componentType": 5126, "count": count, "type": "VEC3",
             "min": [0, 0, 0], "max": [0, 0, 0.01]},
            {"bufferView": 2, "componentType": 5123, "count": 3, "type": "SCALAR"},
        ],
    }
    if extra:
        extra(doc)
    return doc, binary


def glb(doc, binary):
    j = json.dumps(doc).encode()
    j += b" " * (-len(j) % 4)
    b = binary + b"\0" * (-len(binary) % 4)
    body = struct.pack("<II", len(j), 0x4E4F534A) + j + struct.pack("<II", len(b), 0x004E4942) + b
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def gltfs():
    good = glb(*gltf_doc())
    put("gltf/good.glb", good)
    put("gltf/truncated.glb", good[: len(good) - 30])
    put("gltf/wrong_magic.glb", b"glTX" + good[4:])
    put("gltf/huge_length.glb", good[:8] + struct.pack("<I", 0xFFFFFFF0) + good[12:])
    put("gltf/huge_count.glb", glb(*gltf_doc(count=100_000_000)))
    put("gltf/index_out_of_range.glb", glb(*gltf_doc(index_max=60000)))
    put("gltf/nan_position.glb", glb(*gltf_doc(positions=[0, 0, 0, float("nan"), 0, 0, 0, 0.1, 0])))
    put("gltf/inf_position.glb", glb(*gltf_doc(positions=[0, 0, 0, float("inf"), 0, 0, 0, 0.1, 0])))

    def wrong_type(d):
        d["accessors"][0]["type"] = "VEC2"
    put("gltf/wrong_type.glb", glb(*gltf_doc(extra=wrong_type)))

    def dup_names(d):
        d["meshes"][0]["primitives"][0]["targets"].append({"POSITION": 1})
        d["meshes"][0]["extras"]["targetNames"] = ["s", "s"]
    put("gltf/duplicate_target.glb", glb(*gltf_doc(extra=dup_names)))
    # A JSON glTF whose buffer is an external file outside the rig's directory.
    doc, _ = gltf_doc(uri="../../../../../../etc/hostname")
    put("gltf/external_uri.gltf", json.dumps(doc))
    doc, _ = gltf_doc(uri="missing.bin")
    put("gltf/missing_buffer.gltf", json.dumps(doc))
    put("gltf/wrong_encoding.gltf", utf16(json.dumps(gltf_doc(uri="missing.bin")[0])))
    put("gltf/not_gltf.glb", b"this is not a glTF file at all\n")
    # Found by the gltf fuzz target: "accessors" misspelt, so POSITION names an accessor that
    # does not exist (the gltf crate's validation indexed it and panicked).
    doc, _ = gltf_doc(uri="missing.bin")
    doc["accsesors"] = doc.pop("accessors")
    put("gltf/position_accessor_missing.gltf", json.dumps(doc))

    def cycle(d):
        d["nodes"][0]["children"] = [0]
    put("gltf/node_cycle.glb", glb(*gltf_doc(extra=cycle)))


# ---------------------------------------------------------------------------------------------
# Plates: PNG, TIFF, OpenEXR; and flow EXRs

def png(w, h, color_type=2, depth=8, rows=None, ihdr_w=None, ihdr_h=None):
    ch = {0: 1, 2: 3, 4: 2, 6: 4}[color_type]
    raw = rows if rows is not None else b"".join(
        b"\0" + bytes((x * 7 + y * 3 + c) % 256 for x in range(w) for c in range(ch)) for y in range(h))

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", ihdr_w if ihdr_w is not None else w,
                       ihdr_h if ihdr_h is not None else h, depth, color_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw))
            + chunk(b"IEND", b""))


def tiff(w, h, samples=3, bits=8, data=None, declared_w=None):
    """Baseline little-endian uncompressed RGB (or grey) TIFF, one strip."""
    data = data if data is not None else bytes((i * 5) % 256 for i in range(w * h * samples))
    entries = [
        (256, 4, 1, declared_w if declared_w is not None else w),  # ImageWidth
        (257, 4, 1, h),  # ImageLength
        (258, 3, 1, bits),  # BitsPerSample (one value: fine for grey, offset for RGB below)
        (259, 3, 1, 1),  # Compression: none
        (262, 3, 1, 2 if samples == 3 else 1),  # Photometric
        (273, 4, 1, 0),  # StripOffsets (patched)
        (277, 3, 1, samples),  # SamplesPerPixel
        (278, 4, 1, h),  # RowsPerStrip
        (279, 4, 1, len(data)),  # StripByteCounts
    ]
    bps_offset = 8
    extra = b""
    if samples > 1:
        extra = struct.pack("<" + "H" * samples, *([bits] * samples))
    ifd_offset = 8 + len(extra)
    n = len(entries)
    data_offset = ifd_offset + 2 + 12 * n + 4
    out = b""
    for tag, typ, count, value in entries:
        if tag == 258 and samples > 1:
            out += struct.pack("<HHII", tag, typ, samples, bps_offset)
        elif tag == 273:
            out += struct.pack("<HHII", tag, typ, count, data_offset)
        elif typ == 3:
            out += struct.pack("<HHIHH", tag, typ, count, value, 0)
        else:
            out += struct.pack("<HHII", tag, typ, count, value)
    return (b"II*\0" + struct.pack("<I", ifd_offset) + extra + struct.pack("<H", n) + out
            + struct.pack("<I", 0) + data)


def exr(w, h, channels=("B", "G", "R"), pixel=lambda c, x, y: 0.25, data_window=None,
        pixel_type=2):
    """Uncompressed scan-line OpenEXR, FLOAT (2) or HALF (1) channels."""
    def attr(name, typ, value):
        return name.encode() + b"\0" + typ.encode() + b"\0" + struct.pack("<I", len(value)) + value
    chans = sorted(channels)
    chlist = b"".join(c.encode() + b"\0" + struct.pack("<iBBBBii", pixel_type, 0, 0, 0, 0, 1, 1)
                      for c in chans) + b"\0"
    dw = data_window or (0, 0, w - 1, h - 1)
    header = (b"\x76\x2f\x31\x01" + struct.pack("<I", 2)
              + attr("channels", "chlist", chlist)
              + attr("compression", "compression", b"\0")
              + attr("dataWindow", "box2i", struct.pack("<4i", *dw))
              + attr("displayWindow", "box2i", struct.pack("<4i", 0, 0, w - 1, h - 1))
              + attr("lineOrder", "lineOrder", b"\0")
              + attr("pixelAspectRatio", "float", struct.pack("<f", 1.0))
              + attr("screenWindowCenter", "v2f", struct.pack("<2f", 0, 0))
              + attr("screenWindowWidth", "float", struct.pack("<f", 1.0))
              + b"\0")
    fmt = "<f" if pixel_type == 2 else "<e"
    lines = []
    for y in range(h):
        d = b"".join(struct.pack(fmt, pixel(c, x, y)) for c in chans for x in range(w))
        lines.append(struct.pack("<ii", y, len(d)) + d)
    table_end = len(header) + 8 * h
    offsets, pos = [], table_end
    for ln in lines:
        offsets.append(pos)
        pos += len(ln)
    return header + b"".join(struct.pack("<Q", o) for o in offsets) + b"".join(lines)


def plates():
    put("plates/support/camera.cameramodel",
        "{\n    'lensmodel': 'LENSMODEL_PINHOLE',\n    'intrinsics': [ 20.0, 20.0, 7.5, 5.5 ],\n"
        "    'extrinsics': [ 0.0, 0.0, 0.0, 0.0, 0.0, 0.0 ],\n    'imagersize': [ 16, 12 ],\n}\n")
    good = png(16, 12)
    put("plates/support/good.png", good)
    put("plates/truncated.png", good[: len(good) - 20])
    put("plates/wrong_type.png", b"P6\n# a PPM named .png\n16 12\n255\n" + b"\0" * 10)
    put("plates/text.png", "not an image\n")
    put("plates/huge_dimensions.png", png(1, 1, ihdr_w=60000, ihdr_h=60000, rows=b"\0\0\0\0"))
    put("plates/zero_size.png", png(1, 1, ihdr_w=0, ihdr_h=12, rows=b""))
    put("plates/wrong_size_data.png", png(16, 12, rows=b"\0" * 10))
    put("plates/bad_crc.png", good[:29] + bytes([good[29] ^ 0xFF]) + good[30:])
    put("plates/truncated.tif", tiff(16, 12)[:-100])
    put("plates/huge_dimensions.tif", tiff(16, 12, declared_w=1_000_000))
    put("plates/wrong_bits.tif", tiff(16, 12, bits=5))
    good_exr = exr(16, 12)
    put("plates/support/good.exr", good_exr)
    put("plates/truncated.exr", good_exr[: len(good_exr) // 2])
    put("plates/huge_data_window.exr", exr(2, 2, data_window=(0, 0, 99999, 99999))[:600])
    put("plates/nan.exr", exr(16, 12, pixel=lambda c, x, y: float("nan") if (x, y) == (3, 4) else 0.5))
    put("plates/inf.exr", exr(16, 12, pixel=lambda c, x, y: float("inf") if (x, y) == (3, 4) else 0.5))
    put("plates/wrong_magic.exr", b"\x76\x2f\x31\x02" + good_exr[4:])
    put("plates/no_channels.exr", exr(16, 12, channels=()))
    # Flow EXRs (channels u, v).
    flow = exr(16, 12, channels=("u", "v"), pixel=lambda c, x, y: 0.5 if c == "u" else -0.25)
    put("flow/support/good.exr", flow)
    put("flow/truncated.exr", flow[: len(flow) // 2])
    put("flow/wrong_channels.exr", exr(16, 12))
    put("flow/huge_data_window.exr",
        exr(2, 2, channels=("u", "v"), data_window=(0, 0, 99999, 99999))[:600])
    put("flow/nan.exr", exr(16, 12, channels=("u", "v"),
                            pixel=lambda c, x, y: float("nan") if (x, y) == (5, 5) else 0.5))
    put("flow/support/half.exr", exr(16, 12, channels=("u", "v"), pixel_type=1))
    put("flow/not_exr.exr", png(4, 4))


# ---------------------------------------------------------------------------------------------
# The model store's manifest.json

ENTRY = {
    "tflite_sha256": "0" * 64,
    "converter_sha256": "1" * 64,
    "onnx_sha256": "2" * 64,
    "jvp_sha256": "3" * 64,
    "conversion_max_rel_error": 1e-6,
}


def models():
    good = json.dumps({"models": {"face_landmark": ENTRY}}, indent=1)
    put("models/truncated.json", good[: len(good) // 2])
    put("models/wrong_type.json", json.dumps({"models": {"face_landmark": dict(ENTRY, onnx_sha256=7)}}))
    put("models/nan.json", good.replace("1e-06", "NaN"))
    put("models/out_of_range.json", good.replace("1e-06", "1e999"))
    put("models/duplicate_key.json", good.replace('"onnx_sha256"', '"jvp_sha256": "x",\n  "onnx_sha256"', 1))
    put("models/unknown_key.json", json.dumps({"models": {"face_landmark": dict(ENTRY, onx_sha256="x")}}))
    put("models/unknown_model.json", json.dumps({"models": {"face_landmrak": ENTRY}}))
    put("models/bad_sha.json", json.dumps({"models": {"face_landmark": dict(ENTRY, onnx_sha256="xyz")}}))
    put("models/wrong_encoding.json", utf16(good))
    put("models/empty.json", "")


def main():
    for d in ("shoot", "tracks", "rig", "gltf", "plates", "flow", "models"):
        shutil.rmtree(os.path.join(HERE, d), ignore_errors=True)
    os.makedirs(os.path.join(HERE, "shoot", "cameras"))
    os.makedirs(os.path.join(HERE, "plates", "support"))
    shoot()
    tracks()
    rigs()
    gltfs()
    plates()
    models()


if __name__ == "__main__":
    main()
