"""Independent check of an sph recording with the MCAP libraries Foxglove's own tools use.

Usage: check_recording.py RECORDING.mcap [REPORT.json]

Decodes every message of every channel with `mcap`, `mcap-protobuf-support` (the protobuf
schemas embedded in the file) and `json` for /stats, and checks the channels against each
other (/stats against /fluid and /diffuse, the domain box and the bodies in every frame) and,
given the report the run wrote, against it: frame count, point counts, diffuse counts by kind
(each kind present in some frame), first points, body
names.
"""

import json
import struct
import sys

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms


class JsonDecoderFactory(McapDecoderFactory):
    """Decodes JSON-encoded channels (our /stats)."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json":
            return lambda data: json.loads(data)
        return None


# The colours of spray, foam and bubbles in /diffuse (the README's recording section).
KIND_COLOURS = [(255, 255, 255, 255), (255, 190, 60, 255), (60, 150, 255, 255)]


def fail(msg):
    print(f"check_recording: FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def main(path, report_path=None):
    expected = None
    if report_path is not None:
        with open(report_path) as f:
            report = json.load(f)
        expected = {fr["time_ns"]: fr for fr in report["frames"]}
    counts = {}
    seen_fluid = {}
    seen_diffuse = {}
    stats = {}
    domain_frames = 0
    up_frames = set()
    bodies = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        if summary is None:
            fail("no summary section: the file was not closed")
        scene = [m for m in reader.iter_metadata() if m.name == "scene"]
        if not scene or "config" not in scene[0].metadata:
            fail("no scene metadata record")
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if schema.encoding == "protobuf":
                # The file's embedded schema and Foxglove's published one must read alike.
                published = {
                    "foxglove.PointCloud": PointCloud,
                    "foxglove.SceneUpdate": SceneUpdate,
                    "foxglove.FrameTransforms": FrameTransforms,
                }
                cls = published.get(schema.name)
                if cls is None:
                    fail(f"{topic}: schema {schema.name} is not a Foxglove well-known schema")
                if cls.FromString(message.data).SerializeToString() != decoded.SerializeToString():
                    fail(f"{topic}: Foxglove's schema decodes the message differently")
            if topic == "/fluid":
                names = [fl.name for fl in decoded.fields]
                if names[:3] != ["x", "y", "z"]:
                    fail(f"/fluid fields {names}")
                n = len(decoded.data) // decoded.point_stride
                first = struct.unpack_from("<3f", decoded.data, 0) if n else None
                seen_fluid[message.log_time] = (n, first)
                if decoded.frame_id != "world":
                    fail(f"/fluid frame_id {decoded.frame_id!r}")
            elif topic == "/stats":
                if channel.message_encoding != "json":
                    fail("/stats is not JSON")
                stats[message.log_time] = decoded
            elif topic == "/bodies":
                names = []
                for e in decoded.entities:
                    if e.id == "domain":
                        domain_frames += 1
                        if len(e.lines[0].points) != 24:
                            fail("domain box is not 12 edges")
                    else:
                        meta = {m.key: m.value for m in e.metadata}
                        if "body" not in meta:
                            fail(f"body {e.id!r} carries no shape metadata")
                        shape = json.loads(meta["body"])
                        if shape.get("name") != e.id:
                            fail(f"body {e.id!r}: metadata names {shape.get('name')!r}")
                        if not (e.cubes or e.spheres or e.cylinders or e.triangles or e.models):
                            fail(f"body {e.id!r} draws nothing")
                        names.append(e.id)
                bodies[message.log_time] = names
            elif topic == "/diffuse":
                names = [fl.name for fl in decoded.fields]
                if "kind" not in names:
                    fail("/diffuse has no kind field")
                offset = next(fl.offset for fl in decoded.fields if fl.name == "kind")
                kinds = decoded.data[offset :: decoded.point_stride] if decoded.point_stride else b""
                seen_diffuse[message.log_time] = [kinds.count(bytes([k])) for k in (0, 1, 2)]
                # Foxglove draws the points in their own colours when a cloud has uint8
                # red, green, blue and alpha fields: one colour a kind, as the README lists.
                channels = []
                for c in ("red", "green", "blue", "alpha"):
                    fl = next((fl for fl in decoded.fields if fl.name == c), None)
                    if fl is None or fl.type != 1:
                        fail(f"/diffuse has no uint8 {c} field")
                    channels.append(decoded.data[fl.offset :: decoded.point_stride])
                for i, k in enumerate(kinds):
                    colour = tuple(ch[i] for ch in channels)
                    if colour != KIND_COLOURS[k]:
                        fail(f"/diffuse point {i} of kind {k} has colour {colour}")
            elif topic == "/tf":
                # world (y up) in z_up, turned +90 degrees about x: y becomes Foxglove's up.
                (t,) = decoded.transforms
                if (t.parent_frame_id, t.child_frame_id) != ("z_up", "world"):
                    fail(f"/tf: {t.parent_frame_id} -> {t.child_frame_id}")
                q, h = t.rotation, 0.5 ** 0.5
                if max(abs(q.x - h), abs(q.y), abs(q.z), abs(q.w - h)) > 1e-12:
                    fail(f"/tf rotation {q}")
                up_frames.add(message.log_time)
            else:
                fail(f"unexpected channel {topic}")
    for t, (n, _) in seen_fluid.items():
        if t not in stats or stats[t]["fluid_count"] != n:
            fail(f"t = {t}: /stats disagrees with /fluid")
    if len(set(map(tuple, bodies.values()))) > 1:
        fail("the bodies change between frames")
    if domain_frames != len(seen_fluid):
        fail(f"the domain box is in {domain_frames} of {len(seen_fluid)} frames")
    if up_frames != set(seen_fluid):
        fail(f"/tf is in {len(up_frames)} of {len(seen_fluid)} frames")
    for t, by_kind in seen_diffuse.items():
        d = stats[t]["diffuse"]
        if by_kind != [d["spray"], d["foam"], d["bubble"]]:
            fail(f"t = {t}: /diffuse holds {by_kind} by kind, /stats says {d}")
    if expected is None:
        print(
            "check_recording: ok:",
            ", ".join(f"{k} {v}" for k, v in sorted(counts.items())),
            f"messages decoded; {len(seen_fluid)} frames consistent across channels;",
            f"bodies {next(iter(bodies.values()), [])}",
        )
        return
    if len(seen_fluid) != len(expected):
        fail(f"{len(seen_fluid)} /fluid frames, the run reported {len(expected)}")
    for t, fr in expected.items():
        if t not in seen_fluid:
            fail(f"no /fluid message at t = {t} ns")
        n, first = seen_fluid[t]
        if n != fr["fluid_count"]:
            fail(f"t = {t}: {n} points, the run reported {fr['fluid_count']}")
        if any(abs(a - b) > 1e-6 * max(1.0, abs(b)) for a, b in zip(first, fr["first_point"])):
            fail(f"t = {t}: first point {first}, the run reported {fr['first_point']}")
        if stats[t]["frame"] != fr["frame"]:
            fail(f"t = {t}: /stats frame {stats[t]['frame']}, the run reported {fr['frame']}")
        if bodies.get(t, []) != fr.get("bodies", []):
            fail(f"t = {t}: bodies {bodies.get(t)}, the run reported {fr.get('bodies')}")
        if "diffuse" in fr:
            d = fr["diffuse"]
            if seen_diffuse.get(t, [0, 0, 0]) != [d["spray"], d["foam"], d["bubble"]]:
                fail(f"t = {t}: /diffuse holds {seen_diffuse.get(t)}, the run reported {d}")
    # The short run CI records is long enough for the bodies to splash: every kind appears.
    if not all(any(k[i] > 0 for k in seen_diffuse.values()) for i in range(3)):
        fail("no frame holds spray, foam and bubbles at some time each: the run emitted too little")
    print(
        "check_recording: ok:",
        ", ".join(f"{k} {v}" for k, v in sorted(counts.items())),
        f"messages decoded; {len(expected)} frames match the run's report;",
        f"diffuse kinds agree with /stats in {len(seen_diffuse)} frames",
    )


if __name__ == "__main__":
    main(*sys.argv[1:3])
