//! Recordings written and read back: identical frames, and damaged files read up to their
//! last intact frame without a panic.

use sph_io::{
    BodyFrame, DiffuseCounts, DiffuseFrame, DiffuseKind, FluidFields, FluidFrame, Frame,
    FrameStats, PhaseMs, RecordOptions, Recorder, Recording, Recovered, RepairError, SceneMeta,
    Shape, repair, repair_with_stop,
};
use std::path::PathBuf;

fn temp(name: &str) -> PathBuf {
    // Emptied at the first use in this process: a folder an earlier test process of the
    // same id left would otherwise hand its recordings and checkpoints to this one.
    static FRESH: std::sync::Once = std::sync::Once::new();
    let dir = std::env::temp_dir().join(format!("sph-io-test-{}", std::process::id()));
    FRESH.call_once(|| {
        std::fs::remove_dir_all(&dir).ok();
    });
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn scene() -> SceneMeta {
    SceneMeta {
        name: "test".into(),
        config: "particle_radius = 0.01\n".into(),
        program_version: "0.1.0".into(),
    }
}

fn bodies(k: usize) -> Vec<BodyFrame> {
    let q = [0.0, (0.1 * k as f32).sin(), 0.0, (0.1 * k as f32).cos()];
    let shapes = [
        Shape::Cuboid {
            half_extents: [0.1, 0.2, 0.3],
        },
        Shape::Ball { radius: 0.25 },
        Shape::Cylinder {
            half_height: 0.5,
            radius: 0.1,
        },
        Shape::Cone {
            half_height: 0.3,
            radius: 0.2,
        },
        Shape::Capsule {
            half_height: 0.2,
            radius: 0.05,
        },
        Shape::Mesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            triangles: vec![[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]],
        },
    ];
    shapes
        .into_iter()
        .enumerate()
        .map(|(i, shape)| BodyFrame {
            name: format!("body-{i}"),
            shape,
            position: [i as f32, 0.5 * k as f32, -1.0],
            rotation: q,
            dynamic: i % 2 == 0,
        })
        .collect()
}

fn frame(k: usize) -> Frame {
    let n = 300 + 7 * k;
    let p = |i: usize, s: f32| [i as f32 * 0.01 * s, (k as f32) * 0.1, -(i as f32) * s];
    let m = 40 + k;
    Frame {
        time_ns: k as u64 * 33_333_333,
        fluid: Some(FluidFrame {
            positions: (0..n).map(|i| p(i, 1.0)).collect(),
            velocities: Some((0..n).map(|i| p(i, -0.5)).collect()),
            densities: Some((0..n).map(|i| 1000.0 + i as f32 * 0.01).collect()),
            pressures: Some((0..n).map(|i| i as f32 * 3.5).collect()),
        }),
        diffuse: Some(DiffuseFrame {
            positions: (0..m).map(|i| p(i, 2.0)).collect(),
            velocities: (0..m).map(|i| p(i, 3.0)).collect(),
            lifetimes: (0..m).map(|i| i as f32 * 0.05).collect(),
            kinds: (0..m)
                .map(|i| [DiffuseKind::Spray, DiffuseKind::Foam, DiffuseKind::Bubble][i % 3])
                .collect(),
        }),
        bodies: bodies(k),
        domain: Some(([0.0; 3], [4.0, 3.0, 1.5])),
        stats: FrameStats {
            time: k as f64 / 30.0,
            frame: k as u64,
            steps: 140 + k as u64,
            dt_min: 2e-4,
            dt_mean: 2.3e-4,
            dt_max: 2.5e-4,
            max_density_error: 0.012,
            projection_iterations: 12 + k as u64,
            density_iterations: 9,
            viscosity_iterations: 4,
            fluid_count: n as u64,
            diffuse: DiffuseCounts {
                spray: 14,
                foam: 13,
                bubble: 13,
            },
            emitted: 5,
            deleted: 2,
            phase_ms: PhaseMs {
                neighbours: 1.5,
                density: 2.5,
                recording: 0.1,
                ..Default::default()
            },
            frame_ms: 4.1,
        },
    }
}

fn write(
    path: &std::path::Path,
    frames: &[Frame],
    options: RecordOptions,
) -> sph_io::RecordSummary {
    let mut rec = Recorder::create(path, &scene(), options).unwrap();
    for f in frames {
        rec.write_frame(f).unwrap();
    }
    rec.finish().unwrap()
}

#[test]
fn frames_round_trip_exactly() {
    let frames: Vec<Frame> = (0..5).map(frame).collect();
    let path = temp("roundtrip.mcap");
    let summary = write(&path, &frames, RecordOptions::default());
    assert_eq!(summary.frames, 5);
    let rec = Recording::open(&path).unwrap();
    let all = rec.read_all();
    assert!(all.complete);
    assert!(all.error.is_none(), "{:?}", all.error);
    assert_eq!(all.scene, Some(scene()));
    assert!(all.frames == frames, "frames differ");
    // The summary a normal MCAP reader uses agrees.
    let bytes = std::fs::read(&path).unwrap();
    let s = mcap::read::Summary::read(&bytes).unwrap().expect("summary");
    let stats = s.stats.expect("statistics");
    assert_eq!(stats.message_count, 5 * 5);
}

/// A second recorder on a file another is writing is refused and leaves it alone: two runs
/// given the same `--out` wrote into one `.partial` and lost one run's frames.
#[test]
fn a_file_being_recorded_is_not_taken_by_a_second_recorder() {
    let frames: Vec<Frame> = (0..3).map(frame).collect();
    let path = temp("taken.mcap");
    let mut first = Recorder::create(&path, &scene(), RecordOptions::default()).unwrap();
    first.write_frame(&frames[0]).unwrap();
    let Err(e) = Recorder::create(&path, &scene(), RecordOptions::default()) else {
        panic!("a second recorder took the file")
    };
    assert!(e.to_string().contains("another process is writing"), "{e}");
    for f in &frames[1..] {
        first.write_frame(f).unwrap();
    }
    first.finish().unwrap();
    let all = Recording::open(&path).unwrap().read_all();
    assert!(all.error.is_none(), "{:?}", all.error);
    assert!(
        all.frames == frames,
        "the first recorder's frames are whole"
    );
    // Finished, the file is free again.
    write(&path, &frames[..1], RecordOptions::default());
}

/// The messages of `frames` recorded into `name`, in file order.
fn messages_of(name: &str, frames: &[Frame]) -> Vec<mcap::Message<'static>> {
    let path = temp(name);
    write(&path, frames, RecordOptions::default());
    let bytes = std::fs::read(&path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            mcap::Message {
                data: std::borrow::Cow::Owned(m.data.into_owned()),
                ..m
            }
        })
        .collect()
}

/// `/tf` places `world` so that its `y` is the viewer frame's `z` (Foxglove's up), and
/// messages of channels the reader does not know, at any time, do not disturb the frames.
#[test]
fn the_up_transform_and_foreign_channels() {
    use foxglove::Decode;
    use foxglove::messages::FrameTransforms;
    let frames: Vec<Frame> = (0..3).map(frame).collect();
    let messages = messages_of("foreign-source.mcap", &frames);
    let tf: Vec<&mcap::Message> = messages
        .iter()
        .filter(|m| m.channel.topic == "/tf")
        .collect();
    assert_eq!(tf.len(), frames.len());
    let t = FrameTransforms::decode(&tf[0].data[..]).unwrap().transforms[0].clone();
    assert_eq!(
        (t.parent_frame_id.as_str(), t.child_frame_id.as_str()),
        ("z_up", "world")
    );
    let q = t.rotation.unwrap();
    // v' = v + 2w(u × v) + 2u × (u × v), with u = (x, y, z): the image of y = (0, 1, 0).
    let (u, w) = ([q.x, q.y, q.z], q.w);
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let y = [0.0, 1.0, 0.0];
    let (c1, c2) = (cross(u, y), cross(u, cross(u, y)));
    let up: Vec<f64> = (0..3)
        .map(|k| y[k] + 2.0 * w * c1[k] + 2.0 * c2[k])
        .collect();
    assert!(
        (up[0]).abs() < 1e-12 && (up[1]).abs() < 1e-12 && (up[2] - 1.0).abs() < 1e-12,
        "{up:?}"
    );
    // The same recording with another tool's messages between and inside the frames.
    let foreign = std::sync::Arc::new(mcap::Channel {
        id: 99,
        topic: "/other-tool".into(),
        schema: None,
        message_encoding: "json".into(),
        metadata: Default::default(),
    });
    let out = temp("foreign.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&out).unwrap(),
        ))
        .unwrap();
        for (k, m) in messages.iter().enumerate() {
            w.write(m).unwrap();
            let extra = mcap::Message {
                channel: foreign.clone(),
                sequence: k as u32,
                log_time: m.log_time + 1 + k as u64,
                publish_time: m.log_time,
                data: std::borrow::Cow::Borrowed(b"{}"),
            };
            w.write(&extra).unwrap();
        }
        w.finish().unwrap();
    }
    let back = Recording::open(&out).unwrap().read_all();
    assert!(back.error.is_none(), "{:?}", back.error);
    assert!(back.frames == frames, "frames differ");
}

/// Rewrites `messages` into a new recording at `name`, keeping those `keep` accepts, with
/// the sequence numbers `renumber` gives (by index among those kept and message).
fn rewrite(
    name: &str,
    messages: &[mcap::Message],
    keep: impl Fn(&mcap::Message) -> bool,
    renumber: impl Fn(usize, &mcap::Message) -> u32,
) -> Recovered {
    let out = temp(name);
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&out).unwrap(),
    ))
    .unwrap();
    for (k, m) in messages.iter().filter(|m| keep(m)).enumerate() {
        let mut m = m.clone();
        m.sequence = renumber(k, &m);
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
    Recording::open(&out).unwrap().read_all()
}

/// A recording filtered by channel (`mcap filter` dropping `/tf`, or `/diffuse`) reads back
/// whole (each channel numbers its messages, as MCAP does; the numbers once ran across
/// channels, so any filtered file read as damaged), and so does one numbered the old way;
/// a message lost from any frame, the first included, or frames lost from the start, are
/// still reported.
#[test]
fn recordings_filtered_by_channel_read_and_lost_messages_are_caught() {
    let frames: Vec<Frame> = (0..4).map(frame).collect();
    let messages = messages_of("to-filter.mcap", &frames);
    let topic = |m: &mcap::Message| m.channel.topic.clone();
    let same = |_: usize, m: &mcap::Message| m.sequence;
    let back = rewrite("no-tf.mcap", &messages, |m| topic(m) != "/tf", same);
    assert!(back.error.is_none(), "{:?}", back.error);
    assert!(back.frames == frames);
    let fluid_only = |m: &mcap::Message| !["/tf", "/diffuse"].contains(&topic(m).as_str());
    let back = rewrite("no-diffuse.mcap", &messages, fluid_only, same);
    assert!(back.error.is_none(), "{:?}", back.error);
    let without: Vec<Frame> = frames
        .iter()
        .map(|f| Frame {
            diffuse: None,
            ..f.clone()
        })
        .collect();
    assert!(back.frames == without);
    // Numbered across channels, as earlier versions wrote.
    let back = rewrite("old.mcap", &messages, |_| true, |k, _| k as u32 + 1);
    assert!(back.error.is_none(), "{:?}", back.error);
    assert!(back.frames == frames);
    // Out of order on a channel.
    let back = rewrite("reordered.mcap", &messages, |_| true, |k, _| 100 - k as u32);
    assert!(back.frames.is_empty());
    assert!(back.error.unwrap().to_string().contains("out of order"));
    // Frame 2's /diffuse lost.
    let t2 = frames[2].time_ns;
    let lost = |m: &mcap::Message| !(topic(m) == "/diffuse" && m.log_time == t2);
    let back = rewrite("lost.mcap", &messages, lost, same);
    assert!(back.frames == frames[..2]);
    let e = back.error.unwrap().to_string();
    assert!(e.contains("frame 2 has no /diffuse"), "{e}");
    // Frame 0's /fluid lost (one frame can span two chunks), and frame 1's /diffuse: frame 0
    // is given only once frame 1 shows it whole.
    let lost = |m: &mcap::Message| !(topic(m) == "/fluid" && m.log_time == 0);
    let back = rewrite("lost-0.mcap", &messages, lost, same);
    assert!(back.frames.is_empty());
    let e = back.error.unwrap().to_string();
    assert!(e.contains("frame 0 has no /fluid"), "{e}");
    let t1 = frames[1].time_ns;
    // The same, the recording breaking off after frame 1's /fluid.
    let cut = |m: &mcap::Message| {
        (m.log_time == 0 && topic(m) != "/fluid") || (m.log_time == t1 && topic(m) == "/fluid")
    };
    let back = rewrite("lost-0-cut.mcap", &messages, cut, same);
    assert!(back.frames.is_empty());
    let e = back.error.unwrap().to_string();
    assert!(e.contains("frame 0 has no /fluid"), "{e}");
    // And with frame 1 lost whole: frame 2 shows it.
    let lost_two =
        |m: &mcap::Message| !(m.log_time == t1 || m.log_time == 0 && topic(m) == "/fluid");
    let back = rewrite("lost-0-and-1.mcap", &messages, lost_two, same);
    assert!(back.frames.is_empty());
    let e = back.error.unwrap().to_string();
    assert!(e.contains("frame 0 has no /fluid"), "{e}");
    let lost = |m: &mcap::Message| !(topic(m) == "/diffuse" && m.log_time == t1);
    let back = rewrite("lost-1.mcap", &messages, lost, same);
    assert!(back.frames == frames[..1]);
    let e = back.error.unwrap().to_string();
    assert!(e.contains("frame 1 has no /diffuse"), "{e}");
    // A recording of one frame is that frame.
    let back = rewrite("single.mcap", &messages, |m| m.log_time == 0, same);
    assert!(back.error.is_none() && back.frames == frames[..1]);
    // The first frame lost.
    let back = rewrite("late.mcap", &messages, |m| m.log_time > 0, same);
    assert!(back.frames.is_empty());
    let e = back.error.unwrap().to_string();
    assert!(e.contains("the first frame is frame 1"), "{e}");
}

#[test]
fn positions_only_recordings_drop_the_other_columns() {
    let frames: Vec<Frame> = (0..2).map(frame).collect();
    let path = temp("positions.mcap");
    let options = RecordOptions {
        fields: FluidFields::POSITIONS,
        ..Default::default()
    };
    write(&path, &frames, options);
    let back = Recording::open(&path).unwrap().read_all();
    let fluid = back.frames[1].fluid.as_ref().unwrap();
    assert_eq!(fluid.positions, frames[1].fluid.as_ref().unwrap().positions);
    assert!(fluid.velocities.is_none() && fluid.densities.is_none() && fluid.pressures.is_none());
    assert_eq!(FluidFields::POSITIONS.bytes_per_point(), 12);
    assert_eq!(FluidFields::ALL.bytes_per_point(), 32);
    assert_eq!(
        FluidFields::parse("position,pressure")
            .unwrap()
            .bytes_per_point(),
        16
    );
    assert!(
        FluidFields::parse("position,colour")
            .unwrap_err()
            .contains("colour")
    );
}

/// Reads a damaged copy; every frame it yields must be the original's frame of that index.
fn read_damaged(bytes: Vec<u8>, original: &[Frame]) -> usize {
    let rec = Recording::from_bytes(bytes);
    let got = rec.read_all();
    assert!(got.frames.len() <= original.len());
    for (k, (a, b)) in got.frames.iter().zip(original).enumerate() {
        assert!(a == b, "frame {k} read back differs from the one written");
    }
    if got.frames.len() < original.len() {
        let e = got.error.expect("a shortened read says why");
        assert!(!e.to_string().is_empty());
    }
    got.frames.len()
}

#[test]
fn truncated_files_are_read_up_to_the_last_complete_frame() {
    let frames: Vec<Frame> = (0..4).map(frame).collect();
    let path = temp("truncate.mcap");
    write(&path, &frames, RecordOptions::default());
    let bytes = std::fs::read(&path).unwrap();
    let mut last = 0;
    let mut counts = Vec::new();
    for cut in 0..bytes.len() {
        let n = read_damaged(bytes[..cut].to_vec(), &frames);
        assert!(n >= last, "cut at {cut}: {n} frames after {last}");
        last = n;
        counts.push(n);
    }
    // Each frame's chunk is closed: every frame becomes readable as soon as it is whole,
    // long before the summary is written.
    for k in 1..=frames.len() {
        assert!(
            counts.contains(&k),
            "no cut point yields exactly {k} frames"
        );
    }
    let data_end = bytes.len() - 1000.min(bytes.len() / 4);
    assert_eq!(
        counts[data_end],
        frames.len(),
        "all frames readable without the summary"
    );
}

#[test]
fn flipped_bytes_never_yield_wrong_frames() {
    let frames: Vec<Frame> = (0..3).map(frame).collect();
    let path = temp("flip.mcap");
    write(&path, &frames, RecordOptions::default());
    let bytes = std::fs::read(&path).unwrap();
    for at in 0..bytes.len() {
        for mask in [0x01u8, 0xff] {
            let mut b = bytes.clone();
            b[at] ^= mask;
            read_damaged(b, &frames);
        }
    }
}

#[test]
fn repair_makes_a_truncated_file_whole() {
    let frames: Vec<Frame> = (0..4).map(frame).collect();
    let path = temp("to-repair.mcap");
    write(&path, &frames, RecordOptions::default());
    let bytes = std::fs::read(&path).unwrap();
    // Cut inside the summary section, after the data: the state a killed run leaves.
    let cut = temp("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 9 / 10]).unwrap();
    let damaged = Recording::open(&cut).unwrap();
    assert!(!damaged.is_complete());
    drop(damaged);
    let fixed = temp("fixed.mcap");
    let report = repair(&cut, &fixed).unwrap();
    assert!(report.frames >= 3);
    let back = Recording::open(&fixed).unwrap().read_all();
    assert!(back.complete && back.error.is_none());
    assert_eq!(back.scene, Some(scene()));
    assert!(back.frames == frames[..report.frames as usize]);
    // Nothing to recover is an error, and leaves no file.
    let empty = temp("empty.mcap");
    std::fs::write(&empty, &bytes[..10]).unwrap();
    let out = temp("nothing.mcap");
    assert!(repair(&empty, &out).is_err());
    assert!(!out.exists());
    // Stopped (a Ctrl-C handler's flag): the destination as it was, no scratch file left.
    std::fs::write(&out, b"\x89MCAP0\r\nan earlier file").unwrap();
    let stop = std::sync::atomic::AtomicBool::new(true);
    let e = repair_with_stop(&cut, &out, &stop).unwrap_err();
    assert!(matches!(e, RepairError::Stopped { frames: 1, .. }), "{e}");
    assert_eq!(
        std::fs::read(&out).unwrap(),
        b"\x89MCAP0\r\nan earlier file"
    );
    let dir = out.parent().unwrap();
    let left: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("nothing.mcap."))
        .collect();
    assert!(left.is_empty(), "scratch files left: {left:?}");
}

/// A frame the reader could not read back is refused by the writer, and nothing of it is
/// written: columns of different lengths (it once panicked slicing them), frame numbers that
/// do not follow one another from 0 (read back as a lost frame), and a frame without a
/// channel the first frame had, or with one it had not (read back as a lost message), or with
/// a number JSON cannot hold, a time before the last frame's or two bodies of one name.
#[test]
fn frames_that_cannot_be_read_back_are_refused() {
    let path = temp("refused.mcap");
    let mut rec = Recorder::create(&path, &scene(), RecordOptions::default()).unwrap();
    let late = Frame {
        stats: FrameStats {
            frame: 4,
            ..Default::default()
        },
        ..Default::default()
    };
    let e = rec.write_frame(&late).unwrap_err();
    assert!(e.to_string().contains("is the first"), "{e}");
    let fluid = |n: usize, v: usize| FluidFrame {
        positions: vec![[0.0; 3]; n],
        velocities: Some(vec![[0.0; 3]; v]),
        densities: None,
        pressures: None,
    };
    let frame = |k: u64, fluid: FluidFrame| Frame {
        time_ns: k * 1000,
        fluid: Some(fluid),
        stats: FrameStats {
            frame: k,
            ..Default::default()
        },
        ..Default::default()
    };
    rec.write_frame(&frame(0, fluid(3, 3))).unwrap();
    let e = rec.write_frame(&frame(1, fluid(3, 2))).unwrap_err();
    assert!(e.to_string().contains("fluid velocities: 2 for 3"), "{e}");
    let mut d = frame(1, fluid(3, 3));
    d.diffuse = Some(DiffuseFrame {
        positions: vec![[0.0; 3]; 2],
        velocities: vec![[0.0; 3]; 2],
        lifetimes: vec![1.0],
        kinds: vec![DiffuseKind::Foam; 2],
    });
    let e = rec.write_frame(&d).unwrap_err();
    assert!(e.to_string().contains("diffuse lifetimes: 1 for 2"), "{e}");
    d.diffuse.as_mut().unwrap().lifetimes.push(2.0);
    let e = rec.write_frame(&d).unwrap_err();
    assert!(
        e.to_string().contains("has /diffuse, unlike the first"),
        "{e}"
    );
    let e = rec.write_frame(&frame(2, fluid(3, 3))).unwrap_err();
    assert!(e.to_string().contains("follows frame 0"), "{e}");
    // JSON has no NaN: `/stats` and `/bodies` would read back `null` and end the recording
    // there.
    let mut nan = frame(1, fluid(3, 3));
    nan.stats.dt_mean = f64::NAN;
    let e = rec.write_frame(&nan).unwrap_err();
    assert!(e.to_string().contains("stats.dt_mean is not finite"), "{e}");
    let mut nan = frame(1, fluid(3, 3));
    nan.bodies = bodies(1);
    nan.bodies[0].position[1] = f32::INFINITY;
    let e = rec.write_frame(&nan).unwrap_err();
    assert!(e.to_string().contains(".position[1] is not finite"), "{e}");
    // A body the reader could not rebuild (every frame of the recording was lost to one).
    for (shape, why) in [
        (Shape::Ball { radius: -1.0 }, "at least 0"),
        (Shape::Ball { radius: 0.0 }, "no extent"),
        (
            Shape::Mesh {
                vertices: vec![[0.0; 3]; 3],
                triangles: vec![[0, 1, 3]],
            },
            "past the mesh's 3 vertices",
        ),
    ] {
        let mut odd = frame(1, fluid(3, 3));
        odd.bodies = bodies(1);
        odd.bodies[0].shape = shape;
        let e = rec.write_frame(&odd).unwrap_err();
        assert!(e.to_string().contains(why), "{e}");
    }
    // Nor does a run ever record a position, velocity, density or pressure that is not
    // finite: the reader takes one for damage.
    let mut nan = frame(1, fluid(3, 3));
    nan.fluid.as_mut().unwrap().positions[2][1] = f32::NAN;
    let e = rec.write_frame(&nan).unwrap_err();
    assert!(
        e.to_string()
            .contains("fluid point 2's position is not finite"),
        "{e}"
    );
    rec.write_frame(&frame(1, fluid(3, 3))).unwrap();
    // A time before the last frame's; two bodies of one name (drawn as one).
    let mut back = frame(2, fluid(3, 3));
    back.time_ns = 500;
    let e = rec.write_frame(&back).unwrap_err();
    assert!(e.to_string().contains("never goes back"), "{e}");
    let mut twins = frame(2, fluid(3, 3));
    twins.bodies = bodies(1);
    twins.bodies[1].name = twins.bodies[0].name.clone();
    let e = rec.write_frame(&twins).unwrap_err();
    assert!(e.to_string().contains("two bodies are named"), "{e}");
    rec.finish().unwrap();
    let back = Recording::open(&path).unwrap().read_all();
    assert!(back.error.is_none(), "{:?}", back.error);
    assert_eq!(back.frames.len(), 2);
}

/// A recording whose `/fluid` holds a value that is not finite (written by another tool, or
/// bytes damaged under valid CRCs) is read up to that frame and named as damaged there: the
/// offline pass once carried the NaNs through, and emitted 7 particles where the clean
/// recording gave 1,007.
#[test]
fn a_value_that_is_not_finite_is_damage() {
    let frames: Vec<Frame> = (0..4).map(frame).collect();
    let messages = messages_of("to-poison.mcap", &frames);
    let t2 = frames[2].time_ns;
    let poisoned: Vec<mcap::Message> = messages
        .iter()
        .map(|m| {
            let mut m = m.clone();
            if m.channel.topic == "/fluid" && m.log_time == t2 {
                // Frame 2's y of every point is 0.2: the first occurrence is a position.
                let y = 0.2_f32.to_le_bytes();
                let mut data = m.data.into_owned();
                let at = data.windows(4).position(|w| w == y).expect("a y");
                data[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
                m.data = std::borrow::Cow::Owned(data);
            }
            m
        })
        .collect();
    let back = rewrite("poisoned.mcap", &poisoned, |_| true, |_, m| m.sequence);
    assert!(back.frames == frames[..2]);
    let e = back.error.expect("damage").to_string();
    assert!(e.contains("position is not finite"), "{e}");
}

/// `/stats` reads back bit for bit, so that a recording copied by `--resume` or `repair` keeps
/// its statistics exactly (a JSON parser that is not correctly rounded moved some by an ulp).
#[test]
fn statistics_read_back_bit_for_bit() {
    let path = temp("stats-bits.mcap");
    let mut rec = Recorder::create(&path, &scene(), RecordOptions::default()).unwrap();
    let values: Vec<f64> = (1..200)
        .map(|k| 0.7 * k as f64 / 3.0 + 1e-17 * k as f64)
        .collect();
    for (k, &v) in values.iter().enumerate() {
        rec.write_frame(&Frame {
            time_ns: k as u64,
            stats: FrameStats {
                frame: k as u64,
                time: v,
                max_density_error: v / 7.0,
                ..Default::default()
            },
            ..Default::default()
        })
        .unwrap();
    }
    rec.finish().unwrap();
    let back = Recording::open(&path).unwrap().read_all();
    for (f, &v) in back.frames.iter().zip(&values) {
        assert_eq!(
            f.stats.time.to_bits(),
            v.to_bits(),
            "{} against {v}",
            f.stats.time
        );
        assert_eq!(f.stats.max_density_error.to_bits(), (v / 7.0).to_bits());
    }
    assert_eq!(back.frames.len(), values.len());
}

/// A damaged summary (a chunk index's offset overwritten, say) makes a recording incomplete,
/// though its frames still read: readers that seek by the index, Foxglove's among them,
/// cannot read it, and `sph repair` rewrites it. (It read as complete.)
#[test]
fn a_summary_that_fails_its_crc_is_not_complete() {
    let frames: Vec<Frame> = (0..3).map(frame).collect();
    let path = temp("summary.mcap");
    write(&path, &frames, RecordOptions::default());
    let bytes = std::fs::read(&path).unwrap();
    assert!(Recording::from_bytes(bytes.clone()).is_complete());
    // The footer (29 bytes before the closing magic) holds the summary's start.
    let footer = bytes.len() - 8 - 29;
    let start = u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().unwrap()) as usize;
    assert!(start > 0 && start < footer, "a summary");
    // The first chunk index (opcode 0x08): its chunk_start_offset, after two times.
    let mut at = start;
    while bytes[at] != 0x08 {
        at += 9 + u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        assert!(at < footer, "a chunk index");
    }
    let mut damaged = bytes.clone();
    damaged[at + 9 + 16..at + 9 + 24].copy_from_slice(&12345_u64.to_le_bytes());
    let rec = Recording::from_bytes(damaged);
    assert!(!rec.is_complete());
    let back = rec.read_all();
    assert!(back.frames == frames, "the frames still read");
}
