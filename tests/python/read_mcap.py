#!/usr/bin/env python3
"""Decode a grainflow MCAP recording with readers nobody here wrote.

Uses the PyPI packages `mcap`, `mcap-protobuf-support` and `numpy`: messages
are decoded through the FileDescriptorSet embedded in the file (no generated
code), and each frame's grain and contact arrays are reconstructed with one
`numpy.frombuffer` per array from the recorded field description and stride.

Prints JSON on stdout: the run metadata and, per frame, the header's index,
step and time, grain ids, positions, velocities, and contact ids and forces.
Floats are printed with `repr` (shortest round-trip), so they compare exactly.

Usage: read_mcap.py FILE
"""

import json
import sys

try:
    import numpy as np
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
except ImportError as e:  # pragma: no cover - reported to the Rust test
    sys.stderr.write(
        f"missing Python package ({e}); run: pip install mcap mcap-protobuf-support numpy\n"
    )
    sys.exit(3)

# grainflow.NumericType -> numpy dtype (little-endian).
DTYPES = {1: "<u1", 2: "<i1", 3: "<u2", 4: "<i2", 5: "<u4", 6: "<i4", 7: "<f4", 8: "<f8", 9: "<u8", 10: "<i8"}


def record_dtype(msg):
    """A numpy structured dtype from a PackedRecords message's description."""
    names, formats, offsets = [], [], []
    for f in msg.fields:
        names.append(f.name)
        base = DTYPES[f.type]
        formats.append(base if f.count == 1 else (base, (f.count,)))
        offsets.append(f.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.stride})


def unpack(msg):
    arr = np.frombuffer(msg.data, dtype=record_dtype(msg), count=msg.count)
    assert arr.shape == (msg.count,)
    return arr


def floats(a):
    return [[float(x) for x in row] for row in a]


def main(path):
    frames = {}
    metadata = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for m in reader.iter_metadata():
            metadata[m.name] = dict(m.metadata)
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages(
            topics=["/grainflow/header", "/grainflow/grains", "/grainflow/contacts"]
        ):
            if channel.message_encoding != "protobuf" or schema.encoding != "protobuf":
                raise SystemExit(f"unexpected encoding on {channel.topic}")
            fr = frames.setdefault(msg.frame_index, {})
            if channel.topic == "/grainflow/header":
                fr["frame_index"] = msg.frame_index
                fr["step"] = msg.step
                fr["time"] = msg.time
                fr["log_time"] = message.log_time
                fr["grain_count"] = msg.grain_count
                fr["contact_count"] = msg.contact_count
            elif channel.topic == "/grainflow/grains":
                g = unpack(msg)
                fr["grain_ids"] = [int(x) for x in g["id"]]
                fr["positions"] = floats(g["position"])
                fr["velocities"] = floats(g["velocity"])
            else:
                c = unpack(msg)
                fr["contact_ij"] = [[int(i), int(j)] for i, j in zip(c["i"], c["j"])]
                fr["forces"] = floats(c["force"])
    out = {"metadata": metadata.get("grainflow", {}), "frames": [frames[k] for k in sorted(frames)]}
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
