//! `sph plot` writes well-formed PNG and SVG files whose data series are the recording's
//! `/stats`.

use sph_io::Recording;
use std::path::PathBuf;
use std::process::Command;

fn sph() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sph"))
}

fn temp(name: &str) -> PathBuf {
    // Emptied at the first use in this process: a folder an earlier test process of the
    // same id left would otherwise hand its recordings and checkpoints to this one.
    static FRESH: std::sync::Once = std::sync::Once::new();
    let dir = std::env::temp_dir().join(format!("sph-plot-test-{}", std::process::id()));
    FRESH.call_once(|| {
        std::fs::remove_dir_all(&dir).ok();
    });
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn plots_are_well_formed_and_match_the_stats() {
    let mut recordings = Vec::new();
    for rule in ["entropy", "wave-crest"] {
        let out = temp(&format!("{rule}.mcap"));
        let o = sph()
            .args([
                "run",
                "moving-cylinders",
                "--particle-radius",
                "3",
                "--duration",
                "0.6",
            ])
            .args(["--quiet", "--time-two-way", "--diffuse-rule", rule])
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        recordings.push(out);
    }
    let dir = temp("plots");
    let o = sph()
        .arg("plot")
        .args(&recordings)
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let fonts = resvg::usvg::fontdb::Database::new();
    let options = resvg::usvg::Options {
        fontdb: std::sync::Arc::new(fonts),
        ..Default::default()
    };
    let mut names = vec!["figure10_rules".to_string()];
    for rule in ["entropy", "wave-crest"] {
        for chart in [
            "figure14_diffuse_by_kind",
            "figure16_time_per_frame",
            "phases_stacked",
        ] {
            names.push(format!("{rule}/{chart}"));
        }
    }
    for name in &names {
        let svg = std::fs::read_to_string(dir.join(format!("{name}.svg"))).unwrap();
        let tree = resvg::usvg::Tree::from_str(&svg, &options).expect("well-formed SVG");
        assert!(tree.size().width() > 100.0);
        let png = std::fs::read(dir.join(format!("{name}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{name}");
        assert!(png.len() > 5_000, "{name}: {} bytes", png.len());
    }
    // The plotted series are the recordings' /stats, frame by frame.
    let data: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("plots.json")).unwrap()).unwrap();
    for (k, rule) in ["entropy", "wave-crest"].into_iter().enumerate() {
        let frames = Recording::open(&recordings[k]).unwrap().read_all().frames;
        let stats: Vec<_> = frames.iter().skip(1).map(|f| &f.stats).collect();
        let kinds = &data[format!("{rule}/figure14_diffuse_by_kind")]["series"];
        for (s, pick) in [
            (
                0,
                (|f: &sph_io::FrameStats| f.diffuse.spray) as fn(&sph_io::FrameStats) -> u64,
            ),
            (1, |f| f.diffuse.foam),
            (2, |f| f.diffuse.bubble),
        ] {
            let points = kinds[s]["points"].as_array().unwrap();
            assert_eq!(points.len(), stats.len());
            for (p, f) in points.iter().zip(&stats) {
                assert_eq!(p[0].as_f64().unwrap(), f.time);
                assert_eq!(p[1].as_f64().unwrap(), pick(f) as f64);
            }
        }
        let timing = &data[format!("{rule}/figure16_time_per_frame")]["series"];
        let lines = timing.as_array().unwrap();
        assert_eq!(lines.len(), 3, "fluid, one-way, two-way");
        for (i, f) in stats.iter().enumerate() {
            let p = &f.phase_ms;
            let fluid = p.neighbours + p.density + p.forces + p.integration + p.rigid_coupling;
            let one_way = fluid + p.diffuse_generation + p.diffuse_advection;
            let two_way = one_way + p.two_way_search;
            for (line, want) in lines.iter().zip([fluid, one_way, two_way]) {
                let got = line["points"][i][1].as_f64().unwrap();
                assert!(
                    (got - want).abs() <= 1e-9 * want.max(1.0),
                    "{got} vs {want}"
                );
            }
        }
        // The stacked phases add up to the frame's time; the two-way baseline is not one.
        let phases = data[format!("{rule}/phases_stacked")]["series"]
            .as_array()
            .unwrap();
        assert!(phases.iter().all(|s| s["label"] != "two-way search"));
        for (i, f) in stats.iter().enumerate() {
            let sum: f64 = phases
                .iter()
                .map(|s| s["points"][i][1].as_f64().unwrap())
                .sum();
            let want = f.phase_ms.total();
            assert!(
                (sum - want).abs() <= 1e-9 * want.max(1.0),
                "{sum} vs {want}"
            );
        }
        let total: Vec<f64> = stats
            .iter()
            .map(|f| (f.diffuse.spray + f.diffuse.foam + f.diffuse.bubble) as f64)
            .collect();
        let compared = data["figure10_rules"]["series"][k]["points"]
            .as_array()
            .unwrap();
        let got: Vec<f64> = compared.iter().map(|p| p[1].as_f64().unwrap()).collect();
        assert_eq!(got, total);
    }
    // A recording cut short (a killed run) is plotted from its complete frames, with a
    // warning that names the repair.
    let bytes = std::fs::read(&recordings[0]).unwrap();
    let cut = temp("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let o = sph()
        .arg("plot")
        .arg(&cut)
        .arg("--out")
        .arg(temp("cut-plots"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("warning:") && err.contains("sph repair"),
        "{err}"
    );
    // Plotting again over its own files replaces them; over a file of another kind, or
    // through a symbolic link, it is refused and leaves them as they were.
    let again = |dir: &PathBuf| {
        sph()
            .arg("plot")
            .arg(&recordings[0])
            .arg("--out")
            .arg(dir)
            .output()
            .unwrap()
    };
    let dir = temp("replotted");
    assert!(again(&dir).status.success());
    assert!(again(&dir).status.success());
    // Refused, it writes nothing (its figures were once written before the refusal); a JSON
    // file of another program is of another kind too (any file starting with `{` passed).
    let figure = dir.join("figure16_time_per_frame.svg");
    for notes in [b"notes".as_slice(), b"{\"mine\": 1}"] {
        std::fs::write(dir.join("plots.json"), notes).unwrap();
        // Written by the runs above, then not again by the refused one.
        std::fs::remove_file(&figure).ok();
        let o = again(&dir);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(
            err.contains("plots.json") && err.contains("not overwritten"),
            "{err}"
        );
        assert_eq!(std::fs::read(dir.join("plots.json")).unwrap(), notes);
        assert!(!figure.exists(), "a figure was written before the refusal");
    }
    std::fs::remove_file(dir.join("plots.json")).unwrap();
    assert!(again(&dir).status.success());
    std::fs::remove_file(dir.join("plots.json")).unwrap();
    let png = dir.join("figure14_diffuse_by_kind.png");
    std::fs::remove_file(&png).unwrap();
    std::os::unix::fs::symlink(&recordings[1], &png).unwrap();
    let before = std::fs::read(&recordings[1]).unwrap();
    let o = again(&dir);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("symbolic link"), "{err}");
    assert_eq!(
        std::fs::read(&recordings[1]).unwrap(),
        before,
        "the recording is intact"
    );
    // A file that is not a recording is an error, not a panic.
    let junk = temp("junk.mcap");
    std::fs::write(&junk, b"nope").unwrap();
    let o = sph()
        .arg("plot")
        .arg(&junk)
        .arg("--out")
        .arg(temp("junk-plots"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}
