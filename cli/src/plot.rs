//! `sph plot` and `sph compare`: the paper's evaluation figures made from recordings'
//! `/stats` — Figure 14 (live diffuse particles by kind), Figure 16 (time per frame of the
//! fluid alone, with the one-way pass, with the two-way search), Figure 10 (diffuse counts of
//! two generation rules) and the time per frame by phase, stacked.
//!
//! Each plot is written as SVG (text left to the viewer's fonts) and as PNG rendered from the
//! SVG by `resvg` with the system's fonts, plus `plots.json` with every series plotted.

use anyhow::{Context, Result, bail};
use sph_io::{FrameStats, Recording};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One line of a chart.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Series {
    pub label: String,
    /// `(x, y)` points.
    pub points: Vec<(f64, f64)>,
}

/// A chart: lines, or areas stacked in order.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Chart {
    pub name: String,
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub stacked: bool,
    pub series: Vec<Series>,
}

const COLOURS: [&str; 8] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
];
const W: f64 = 880.0;
const H: f64 = 480.0;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 270.0;
const TOP: f64 = 50.0;
const BOTTOM: f64 = 60.0;

/// A "nice" step for about `n` ticks over `span`.
fn tick_step(span: f64, n: f64) -> f64 {
    let raw = (span / n).max(f64::MIN_POSITIVE);
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    mag * if f < 1.5 {
        1.0
    } else if f < 3.5 {
        2.0
    } else if f < 7.5 {
        5.0
    } else {
        10.0
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn fmt_tick(v: f64, step: f64) -> String {
    if v.abs() >= 1e5 {
        format!("{v:.1e}")
    } else if step >= 1.0 {
        format!("{v:.0}")
    } else {
        let digits = (-step.log10()).ceil().max(0.0) as usize;
        format!("{v:.digits$}")
    }
}

impl Chart {
    /// The series as drawn: cumulative sums when stacked.
    fn drawn(&self) -> Vec<Series> {
        if !self.stacked {
            return self.series.clone();
        }
        let mut acc: Vec<(f64, f64)> = Vec::new();
        self.series
            .iter()
            .map(|s| {
                if acc.is_empty() {
                    acc = s.points.iter().map(|&(x, _)| (x, 0.0)).collect();
                }
                for (a, p) in acc.iter_mut().zip(&s.points) {
                    a.1 += p.1;
                }
                Series {
                    label: s.label.clone(),
                    points: acc.clone(),
                }
            })
            .collect()
    }

    pub fn to_svg(&self) -> String {
        let drawn = self.drawn();
        let all = drawn.iter().flat_map(|s| s.points.iter());
        let (mut x0, mut x1, mut y1) = (f64::MAX, f64::MIN, 0.0f64);
        for &(x, y) in all {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
        if x0 > x1 {
            (x0, x1) = (0.0, 1.0);
        }
        if x1 <= x0 {
            x1 = x0 + 1.0;
        }
        if y1 <= 0.0 {
            y1 = 1.0;
        }
        let ys = tick_step(y1, 5.0);
        let y1 = (y1 / ys).ceil() * ys;
        let xs = tick_step(x1 - x0, 8.0);
        let (pw, ph) = (W - LEFT - RIGHT, H - TOP - BOTTOM);
        let px = |x: f64| LEFT + (x - x0) / (x1 - x0) * pw;
        let py = |y: f64| TOP + ph - y / y1 * ph;
        let mut s = String::new();
        let _ = write!(
            s,
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" \
             viewBox=\"0 0 {W} {H}\" font-family=\"DejaVu Sans, Helvetica, Arial, sans-serif\" \
             font-size=\"13\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
             <text x=\"{}\" y=\"28\" font-size=\"16\" text-anchor=\"middle\">{}</text>\n",
            LEFT + pw / 2.0,
            escape(&self.title)
        );
        // Grid and ticks.
        let mut y = 0.0;
        while y <= y1 + ys * 1e-9 {
            let _ = writeln!(
                s,
                "<line x1=\"{LEFT}\" x2=\"{}\" y1=\"{py:.1}\" y2=\"{py:.1}\" stroke=\"#ddd\"/>\
                 <text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
                LEFT + pw,
                LEFT - 6.0,
                py(y) + 4.0,
                fmt_tick(y, ys),
                py = py(y)
            );
            y += ys;
        }
        let mut x = (x0 / xs).ceil() * xs;
        while x <= x1 + xs * 1e-9 {
            let _ = writeln!(
                s,
                "<line x1=\"{px:.1}\" x2=\"{px:.1}\" y1=\"{TOP}\" y2=\"{}\" stroke=\"#eee\"/>\
                 <text x=\"{px:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
                TOP + ph,
                TOP + ph + 18.0,
                fmt_tick(x, xs),
                px = px(x)
            );
            x += xs;
        }
        let _ = write!(
            s,
            "<rect x=\"{LEFT}\" y=\"{TOP}\" width=\"{pw}\" height=\"{ph}\" fill=\"none\" \
             stroke=\"black\"/>\n<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n\
             <text transform=\"translate(20 {}) rotate(-90)\" text-anchor=\"middle\">{}</text>\n",
            LEFT + pw / 2.0,
            H - 15.0,
            escape(&self.x_label),
            TOP + ph / 2.0,
            escape(&self.y_label)
        );
        // Series, the last stacked layer first so lower ones paint over it.
        let order: Vec<usize> = if self.stacked {
            (0..drawn.len()).rev().collect()
        } else {
            (0..drawn.len()).collect()
        };
        for k in order {
            let series = &drawn[k];
            if series.points.is_empty() {
                continue;
            }
            let colour = COLOURS[k % COLOURS.len()];
            let path: Vec<String> = series
                .points
                .iter()
                .map(|&(x, y)| format!("{:.2},{:.2}", px(x), py(y)))
                .collect();
            if self.stacked {
                let first = series.points[0].0;
                let last = series.points[series.points.len() - 1].0;
                let _ = writeln!(
                    s,
                    "<polygon points=\"{:.2},{:.2} {} {:.2},{:.2}\" fill=\"{colour}\" \
                     fill-opacity=\"0.85\" stroke=\"none\"/>",
                    px(first),
                    py(0.0),
                    path.join(" "),
                    px(last),
                    py(0.0)
                );
            } else {
                let _ = writeln!(
                    s,
                    "<polyline points=\"{}\" fill=\"none\" stroke=\"{colour}\" \
                     stroke-width=\"1.8\"/>",
                    path.join(" ")
                );
            }
        }
        // Legend.
        for (k, series) in self.series.iter().enumerate() {
            let y = TOP + 10.0 + 22.0 * k as f64;
            let x = LEFT + pw + 14.0;
            let _ = writeln!(
                s,
                "<rect x=\"{x}\" y=\"{y}\" width=\"14\" height=\"14\" fill=\"{}\"/>\
                 <text x=\"{}\" y=\"{}\">{}</text>",
                COLOURS[k % COLOURS.len()],
                x + 20.0,
                y + 12.0,
                escape(&series.label)
            );
        }
        s.push_str("</svg>\n");
        s
    }

    /// Renders `<dir>/<name>.svg` and `<dir>/<name>.png`, to be written by [`write_all`].
    pub fn render(&self, dir: &Path, fonts: &resvg::usvg::fontdb::Database) -> Result<[Output; 2]> {
        let svg = self.to_svg();
        let options = resvg::usvg::Options {
            fontdb: std::sync::Arc::new(fonts.clone()),
            ..Default::default()
        };
        let tree = resvg::usvg::Tree::from_str(&svg, &options).context("invalid SVG")?;
        let size = tree.size().to_int_size();
        let mut pixmap = resvg::tiny_skia::Pixmap::new(size.width(), size.height())
            .context("cannot allocate the PNG")?;
        resvg::render(&tree, Default::default(), &mut pixmap.as_mut());
        let png = pixmap.encode_png().context("cannot encode the PNG")?;
        Ok([
            Output {
                path: dir.join(format!("{}.svg", self.name)),
                bytes: svg.into_bytes(),
                kind: Kind::Svg,
            },
            Output {
                path: dir.join(format!("{}.png", self.name)),
                bytes: png,
                kind: Kind::Png,
            },
        ])
    }
}

/// A file `sph plot` writes.
pub struct Output {
    path: PathBuf,
    bytes: Vec<u8>,
    kind: Kind,
}

/// What an [`Output`] holds, and so what an existing file must be to be replaced.
#[derive(Clone, Copy)]
enum Kind {
    Svg,
    Png,
    Json,
}

impl Output {
    /// Refuses a destination that is a symbolic link (one once turned a recording it pointed
    /// to into a PNG), a folder, or a file of another kind.
    fn check(&self) -> Result<()> {
        let path = &self.path;
        if std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink()) {
            bail!(
                "{} is a symbolic link: plots are not written through links",
                path.display()
            );
        }
        match self.kind {
            Kind::Svg => sph_io::files::check_replaceable(path, b"<svg", "an SVG figure"),
            Kind::Png => sph_io::files::check_replaceable(path, b"\x89PNG", "a PNG image"),
            Kind::Json => sph_io::files::check_json_replaceable(
                path,
                |o| {
                    o.values().all(|c| {
                        c.as_object()
                            .is_some_and(|c| c.contains_key("name") && c.contains_key("series"))
                    })
                },
                "a JSON file of sph plot",
            ),
        }
        .map_err(anyhow::Error::msg)
    }
}

/// Writes `outputs`, each under a scratch name renamed into place, once every destination
/// has been checked: a refused one leaves every file as it was (the figures before it were
/// once written, and then the command failed).
fn write_all(outputs: &[Output]) -> Result<()> {
    for o in outputs {
        o.check()?;
    }
    for o in outputs {
        sph_io::files::write_replacing(&o.path, &o.bytes)
            .with_context(|| format!("cannot write {}", o.path.display()))?;
    }
    Ok(())
}

/// A recording's per-frame statistics and the generation rule its scene used.
pub struct Stats {
    pub label: String,
    pub rule: Option<String>,
    pub frames: Vec<FrameStats>,
}

pub fn read_stats(path: &Path) -> Result<Stats> {
    let recording = Recording::open(path)?;
    // Only the statistics are kept, one frame decoded at a time.
    let mut frames = Vec::new();
    let mut error = None;
    for frame in recording.frames() {
        match frame {
            Ok(f) => frames.push(f.stats),
            Err(e) => error = Some(e),
        }
    }
    match (&error, frames.len()) {
        (Some(e), 0) => bail!("{}: {e}", path.display()),
        (None, 0) => bail!("{}: no frame", path.display()),
        // A run killed mid-way: its complete frames are plotted.
        (Some(e), n) => eprintln!(
            "warning: {}: {e}; plotting its {n} complete frames (`sph repair` closes the file)",
            path.display()
        ),
        (None, _) => {}
    }
    let rule = recording.scene().and_then(|m| {
        let scene = crate::scene::Scene::parse(&m.config, "scene").ok()?;
        let d = scene.diffuse?;
        let rule = serde_json::to_value(d.rule).ok()?;
        let mut label = rule.as_str()?.to_string();
        if d.coupling == Some(false) {
            label.push_str(", no coupling");
        }
        Some(label)
    });
    // The label names the recording's folder of plots: never `.`, `..` or empty.
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty() && s != "." && s != "..")
        .unwrap_or_else(|| "recording".into());
    Ok(Stats {
        label: stem,
        rule,
        frames,
    })
}

fn series(label: &str, s: &Stats, f: impl Fn(&FrameStats) -> f64) -> Series {
    Series {
        label: label.to_string(),
        // Frame 0 has no steps behind it: its times are empty, its counts zero.
        points: s.frames.iter().skip(1).map(|x| (x.time, f(x))).collect(),
    }
}

fn fluid_ms(p: &sph_io::PhaseMs) -> f64 {
    p.neighbours + p.density + p.forces + p.integration + p.rigid_coupling
}

/// The plots of one recording.
pub fn charts_of(s: &Stats) -> Vec<Chart> {
    let mut charts = vec![
        Chart {
            name: "figure14_diffuse_by_kind".into(),
            title: format!("Live diffuse particles by kind — {}", s.label),
            x_label: "simulated time (s)".into(),
            y_label: "particles".into(),
            stacked: false,
            series: vec![
                series("spray", s, |f| f.diffuse.spray as f64),
                series("foam", s, |f| f.diffuse.foam as f64),
                series("bubble", s, |f| f.diffuse.bubble as f64),
            ],
        },
        Chart {
            name: "figure16_time_per_frame".into(),
            title: format!("Time per frame — {}", s.label),
            x_label: "simulated time (s)".into(),
            y_label: "wall time per frame (ms)".into(),
            stacked: false,
            series: {
                let mut v = vec![
                    series("fluid alone", s, |f| fluid_ms(&f.phase_ms)),
                    series("fluid + one-way diffuse", s, |f| {
                        fluid_ms(&f.phase_ms)
                            + f.phase_ms.diffuse_generation
                            + f.phase_ms.diffuse_advection
                    }),
                ];
                if s.frames.iter().any(|f| f.phase_ms.two_way_search > 0.0) {
                    v.push(series("fluid + one-way + two-way search", s, |f| {
                        fluid_ms(&f.phase_ms)
                            + f.phase_ms.diffuse_generation
                            + f.phase_ms.diffuse_advection
                            + f.phase_ms.two_way_search
                    }));
                }
                v
            },
        },
    ];
    type Phase = (&'static str, fn(&sph_io::PhaseMs) -> f64);
    // The phases of a frame's time; the two-way search is a baseline timed beside it
    // (Figure 16), not part of it.
    let phases: [Phase; 8] = [
        ("neighbours", |p| p.neighbours),
        ("density", |p| p.density),
        ("forces", |p| p.forces),
        ("integration", |p| p.integration),
        ("rigid coupling", |p| p.rigid_coupling),
        ("diffuse generation", |p| p.diffuse_generation),
        ("diffuse advection", |p| p.diffuse_advection),
        ("recording", |p| p.recording),
    ];
    charts.push(Chart {
        name: "phases_stacked".into(),
        title: format!("Time per frame by phase — {}", s.label),
        x_label: "simulated time (s)".into(),
        y_label: "wall time per frame (ms)".into(),
        stacked: true,
        series: phases
            .iter()
            .filter(|(_, f)| s.frames.iter().any(|x| f(&x.phase_ms) > 0.0))
            .map(|(name, f)| series(name, s, |x| f(&x.phase_ms)))
            .collect(),
    });
    charts
}

/// Figure 10: total diffuse particles over time, one line per recording.
pub fn comparison(all: &[Stats]) -> Chart {
    Chart {
        name: "figure10_rules".into(),
        title: "Live diffuse particles: generation rules compared".into(),
        x_label: "simulated time (s)".into(),
        y_label: "diffuse particles".into(),
        stacked: false,
        series: all
            .iter()
            .map(|s| {
                let label = match &s.rule {
                    Some(rule) if *rule != s.label => format!("{} ({rule})", s.label),
                    _ => s.label.clone(),
                };
                series(&label, s, |f| {
                    (f.diffuse.spray + f.diffuse.foam + f.diffuse.bubble) as f64
                })
            })
            .collect(),
    }
}

/// `sph plot`: the plots of each recording (in a folder per recording when there are
/// several) and, for several, the comparison.
pub fn plot(files: &[PathBuf], out: &Path) -> Result<Vec<PathBuf>> {
    if files.is_empty() {
        bail!("give at least one recording");
    }
    let mut stats: Vec<Stats> = files.iter().map(|f| read_stats(f)).collect::<Result<_>>()?;
    // Recordings of the same name from different folders get folders of their own:
    // `run`, `run-2`, `run-3`, … in the order given.
    let mut seen = std::collections::HashSet::new();
    for s in &mut stats {
        let stem = s.label.clone();
        let mut k = 1;
        while !seen.insert(s.label.clone()) {
            k += 1;
            s.label = format!("{stem}-{k}");
        }
    }
    std::fs::create_dir_all(out)
        .with_context(|| format!("--out: cannot create {}", out.display()))?;
    let mut fonts = resvg::usvg::fontdb::Database::new();
    fonts.load_system_fonts();
    let (mut written, mut outputs) = (Vec::new(), Vec::new());
    let mut data = serde_json::Map::new();
    for s in &stats {
        let dir = if stats.len() == 1 {
            out.to_path_buf()
        } else {
            out.join(&s.label)
        };
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        for chart in charts_of(s) {
            outputs.extend(chart.render(&dir, &fonts)?);
            written.push(dir.join(&chart.name));
            data.insert(
                format!("{}/{}", s.label, chart.name),
                serde_json::to_value(&chart)?,
            );
        }
    }
    if stats.len() > 1 {
        let chart = comparison(&stats);
        outputs.extend(chart.render(out, &fonts)?);
        written.push(out.join(&chart.name));
        data.insert(chart.name.clone(), serde_json::to_value(&chart)?);
    }
    outputs.push(Output {
        path: out.join("plots.json"),
        bytes: serde_json::to_string_pretty(&data)?.into_bytes(),
        kind: Kind::Json,
    });
    write_all(&outputs)?;
    Ok(written)
}
