//! `vap report RUN_DIR`: `report.html` in the run folder, with its PNG plots
//! beside it (readable offline: no script, no outside resource).
//!
//! From the run folder's records ([`vap_record`]): the scenario, the link's and
//! the Earth station's records, `mission.mcap` when the run was recorded (the
//! true and estimated tracks), the Earth station's `dem.tif` and
//! `evaluation.json`. Plots:
//! - `report-map.png`: the map (the DEM's hillshade when there is one) with
//!   the rover's track, true and estimated (the true one from `mission.mcap`, or
//!   from `truth-track.csv` when the run was not recorded), the uploaded
//!   program's planned routes and its waypoints, the goals, where the rover
//!   re-routed and where the chassis truly faulted;
//! - `report-track.png`: the same, zoomed on the track (when there is one);
//! - `report-link.png`: every message across the link, from its sending to its
//!   delivery (or its loss), against mission time, with the light time;
//! - `report-localisation.png`: the distance between the rover's estimate and
//!   the truth over time, only when the recording holds both.
//!
//! A plot whose data the run does not have is left out and the report says why.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use plotters::prelude::*;
use vap_clock::MissionTime;
use vap_protocol::MessageKind;
use vap_protocol::keys::Direction;
use vap_protocol::teleprogram::TaskAction;
use vap_record::earth::Body;
use vap_record::foxglove::PoseInFrame;
use vap_record::mcap_file::{McapContents, read_mcap};
use vap_record::{EarthRecord, LinkKind, LinkRecord, read_jsonl};

/// What a run folder holds for the report.
#[derive(Debug, Default)]
pub struct RunData {
    /// The scenario's name and seed (from `scenario.toml`).
    pub name: String,
    /// The link's records.
    pub link: Vec<LinkRecord>,
    /// The Earth station's records.
    pub earth: Vec<EarthRecord>,
    /// The rover's true track (site frame, metres) with mission times.
    pub truth: Vec<(MissionTime, [f64; 2])>,
    /// The rover's estimated track as it left the rover.
    pub estimate: Vec<(MissionTime, [f64; 2])>,
    /// Why there is no recording, or why it stopped early.
    pub recording_note: Option<String>,
    /// Messages in `mission.mcap`.
    pub recorded_messages: usize,
    /// The Earth station's DEM.
    pub dem: Option<vap_dem::Dem>,
    /// `evaluation.json`.
    pub evaluation: Option<vap_record::Evaluation>,
    /// The scenario's goals, site frame, metres.
    pub goals: Vec<[f64; 2]>,
    /// Where the rover re-routed on board (its `Rerouted` events' branch points).
    pub reroutes: Vec<[f64; 2]>,
    /// Where the chassis truly stopped on a fault (`truth-track.csv`), and which.
    pub faults: Vec<([f64; 2], vap_record::truth::FaultKind)>,
}

/// The uploaded teleprogram (from the Earth station's record of it).
fn uploaded(earth: &[EarthRecord]) -> Option<&vap_protocol::Teleprogram> {
    earth.iter().find_map(|r| match r {
        EarthRecord::Sent { body: Body::Message(vap_protocol::Message::TeleprogramUpload { program, .. }), .. } => {
            Some(program)
        }
        _ => None,
    })
}

/// The routes of the uploaded teleprogram's network: id and polyline (site frame, metres).
pub fn routes(earth: &[EarthRecord]) -> Vec<(String, Vec<[f64; 2]>)> {
    uploaded(earth)
        .and_then(|p| p.network.as_ref())
        .map(|n| n.routes.iter().map(|r| (r.id.clone(), r.points_m())).collect())
        .unwrap_or_default()
}

/// The rover's task events as Earth received them (copies the transport dropped left
/// out), with the mission seconds of their sending.
fn task_events(earth: &[EarthRecord]) -> impl Iterator<Item = (f64, &vap_protocol::TaskEventKind)> {
    earth.iter().filter_map(|r| match r {
        EarthRecord::Received {
            sent_s,
            duplicate: false,
            body: Body::Message(vap_protocol::Message::TaskEvent { event, .. }),
            ..
        } => Some((*sent_s, event)),
        _ => None,
    })
}

/// Where the rover decided on board to leave its route, as Earth received its events:
/// the branch points of its `Rerouted` events and the positions of its `Detoured` ones.
pub fn reroutes(earth: &[EarthRecord]) -> Vec<[f64; 2]> {
    use vap_protocol::TaskEventKind::{Detoured, Rerouted};
    task_events(earth)
        .filter_map(|(_, event)| match event {
            Rerouted { via_m, .. } => Some(*via_m),
            Detoured { at_m, .. } => Some(*at_m),
            _ => None,
        })
        .collect()
}

/// The rover's looks as Earth received their `Perceived` events: mission seconds of
/// sending (the end of the look) and the known posts of its fused local map then.
pub fn perception_per_stop(earth: &[EarthRecord]) -> Vec<(f64, u32)> {
    task_events(earth)
        .filter_map(|(sent_s, event)| match event {
            vap_protocol::TaskEventKind::Perceived { known_posts, .. } => Some((sent_s, *known_posts)),
            _ => None,
        })
        .collect()
}

/// The waypoints of the uploaded teleprogram's `move_to` tasks.
pub fn waypoints(earth: &[EarthRecord]) -> Vec<[f64; 2]> {
    uploaded(earth)
        .into_iter()
        .flat_map(|p| &p.tasks)
        .filter_map(|t| match &t.action {
            TaskAction::MoveTo { waypoints } => Some(waypoints.clone()),
            _ => None,
        })
        .flatten()
        .collect()
}

fn track(contents: &McapContents, topic: &str) -> anyhow::Result<Vec<(MissionTime, [f64; 2])>> {
    let poses: Vec<(MissionTime, PoseInFrame)> = contents.decoded(topic).map_err(anyhow::Error::msg)?;
    Ok(poses.into_iter().map(|(_, p)| (p.timestamp.mission_time(), [p.pose.position.x, p.pose.position.y])).collect())
}

/// Reads what the report needs from `run_dir`; a damaged record is an error
/// naming its file and line.
pub fn read_run(run_dir: &Path) -> anyhow::Result<RunData> {
    anyhow::ensure!(run_dir.is_dir(), "{} is not a run folder", run_dir.display());
    let scenario_path = run_dir.join("scenario.toml");
    let scenario = vap_config::Scenario::from_file(&scenario_path)
        .with_context(|| format!("{}: not a run folder (its scenario.toml)", run_dir.display()))?;
    let mut data = RunData {
        name: format!("{} (seed {})", scenario.name, scenario.seed),
        link: read_jsonl(&run_dir.join(vap_record::LINK_RECORDS))?,
        earth: read_jsonl(&run_dir.join(vap_record::EARTH_RECORDS))?,
        goals: scenario.earth.goals.iter().map(|g| g.at).collect(),
        ..RunData::default()
    };
    data.reroutes = reroutes(&data.earth);
    let truth_track = vap_record::truth::read_truth_track(&run_dir.join(vap_record::truth::TRUTH_TRACK))?;
    data.faults = vap_record::truth::fault_onsets(&truth_track)
        .into_iter()
        .filter_map(|r| Some(([r.x_m, r.y_m], r.fault?)))
        .collect();
    let mcap = run_dir.join(vap_record::MISSION_MCAP);
    if mcap.exists() {
        let contents = read_mcap(&mcap)?;
        data.truth = track(&contents, "/mars/truth/pose")?;
        data.estimate = track(&contents, "/mars/rover/pose_estimate")?;
        data.recorded_messages = contents.messages.len();
        data.recording_note = contents.truncated.map(|why| format!("the recording stops early: {why}"));
    } else {
        // The true track as the simulator wrote it (`truth-track.csv`).
        data.truth = truth_track.iter().map(|r| (MissionTime::from_secs_f64(r.t_s), [r.x_m, r.y_m])).collect();
        data.recording_note = Some(if data.truth.is_empty() {
            "no mission.mcap (the run was not recorded) and no truth-track.csv: no true track".into()
        } else {
            "no mission.mcap (the run was not recorded): the true track from truth-track.csv, the estimate from telemetry".into()
        });
        // The estimate as Earth received it.
        data.estimate = data
            .earth
            .iter()
            .filter_map(|r| match r {
                EarthRecord::Received {
                    sent_s,
                    body: Body::Message(vap_protocol::Message::Telemetry { world_from_rover, .. }),
                    ..
                } => Some((MissionTime::from_secs_f64(*sent_s), [world_from_rover.x_m, world_from_rover.y_m])),
                _ => None,
            })
            .collect();
    }
    let dem = run_dir.join("dem.tif");
    if dem.exists() {
        data.dem = Some(vap_dem::Dem::read_geotiff(&dem).with_context(|| format!("reading {}", dem.display()))?);
    }
    data.evaluation = vap_record::Evaluation::read(&run_dir.join(vap_record::Evaluation::FILE))?;
    Ok(data)
}

/// The distance between the estimate and the truth at each estimate's time
/// (the truth at the nearest time, linearly interpolated), seconds and metres.
pub fn localisation_error(estimate: &[(MissionTime, [f64; 2])], truth: &[(MissionTime, [f64; 2])]) -> Vec<(f64, f64)> {
    if truth.len() < 2 {
        return Vec::new();
    }
    estimate
        .iter()
        .filter_map(|&(t, e)| {
            let i = truth.partition_point(|(tt, _)| *tt <= t);
            if i == 0 || i == truth.len() {
                return None;
            }
            let ((t0, a), (t1, b)) = (truth[i - 1], truth[i]);
            let span = (t1 - t0).as_secs_f64();
            let f = if span > 0.0 { (t - t0).as_secs_f64() / span } else { 0.0 };
            let p = [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])];
            Some((t.as_secs_f64(), (e[0] - p[0]).hypot(e[1] - p[1])))
        })
        .collect()
}

/// What [`write_report`] wrote.
#[derive(Debug)]
pub struct ReportOutput {
    /// `report.html`.
    pub html: PathBuf,
    /// The plots written beside it.
    pub plots: Vec<PathBuf>,
    /// The plots left out, and why.
    pub skipped: Vec<String>,
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

const TRUTH: RGBColor = RGBColor(30, 30, 30);
const ESTIMATE: RGBColor = RGBColor(220, 60, 30);
const UPLINK: RGBColor = RGBColor(40, 110, 200);
const DOWNLINK: RGBColor = RGBColor(40, 160, 70);
const RELAY: RGBColor = RGBColor(150, 60, 170);
const ROUTE: RGBColor = RGBColor(250, 250, 250);
const GOAL: RGBColor = RGBColor(230, 170, 0);
const REROUTE: RGBColor = RGBColor(200, 0, 160);
const FAULT: RGBColor = RGBColor(230, 20, 20);

fn extent(points: impl Iterator<Item = [f64; 2]>) -> Option<([f64; 2], [f64; 2])> {
    points.fold(None, |acc, p| match acc {
        None => Some((p, p)),
        Some((lo, hi)) => Some(([lo[0].min(p[0]), lo[1].min(p[1])], [hi[0].max(p[0]), hi[1].max(p[1])])),
    })
}

/// The map: the whole DEM, or (`zoom`) the track and waypoints with a margin.
fn draw_map(
    path: &Path,
    data: &RunData,
    waypoints: &[[f64; 2]],
    routes: &[(String, Vec<[f64; 2]>)],
    zoom: bool,
) -> DrawResult {
    let route_points = routes.iter().flat_map(|(_, r)| r.iter().copied());
    let tracks = data
        .truth
        .iter()
        .chain(&data.estimate)
        .map(|(_, p)| *p)
        .chain(waypoints.iter().copied())
        .chain(route_points)
        .chain(data.goals.iter().copied());
    let (lo, hi) = match (&data.dem, extent(tracks)) {
        (_, Some((lo, hi))) if zoom => ([lo[0] - 3.0, lo[1] - 3.0], [hi[0] + 3.0, hi[1] + 3.0]),
        (Some(dem), _) => {
            let (x0, y0) = dem.origin();
            let s = dem.spacing();
            ([x0 - s / 2.0, y0 - s / 2.0], [x0 + (dem.width() as f64 - 0.5) * s, y0 + (dem.height() as f64 - 0.5) * s])
        }
        (None, Some((lo, hi))) => ([lo[0] - 2.0, lo[1] - 2.0], [hi[0] + 2.0, hi[1] + 2.0]),
        (None, None) => ([-10.0, -10.0], [10.0, 10.0]),
    };
    // Square metres: the same scale on both axes.
    let side = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
    let root = BitMapBackend::new(path, (760, 760)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .margin(20)
        .caption(if zoom { "The rover's track" } else { "The site and the rover's track" }, ("sans-serif", 22))
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d((cx - side / 2.0)..(cx + side / 2.0), (cy - side / 2.0)..(cy + side / 2.0))?;
    chart.configure_mesh().x_desc("east (m)").y_desc("north (m)").light_line_style(RGBColor(235, 235, 235)).draw()?;
    if let Some(dem) = &data.dem {
        let (w, h, rgb) = vap_mapping::site_map::hillshade_rgb(dem);
        let (x0, y0) = dem.origin();
        let s = dem.spacing();
        // The hillshade's row 0 is the northern row; posts outside the view are not drawn.
        let inside = |x: f64, y: f64| (cx - x).abs() <= side / 2.0 + s && (cy - y).abs() <= side / 2.0 + s;
        let post = |r: usize, c: usize| (x0 + c as f64 * s, y0 + (h - 1 - r) as f64 * s);
        let cells = (0..h).flat_map(|r| (0..w).map(move |c| (r, c)));
        chart.draw_series(cells.filter(|&(r, c)| inside(post(r, c).0, post(r, c).1)).map(|(r, c)| {
            let i = 3 * (r * w + c);
            let (x, y) = post(r, c);
            Rectangle::new(
                [(x - s / 2.0, y - s / 2.0), (x + s / 2.0, y + s / 2.0)],
                RGBColor(rgb[i], rgb[i + 1], rgb[i + 2]).filled(),
            )
        }))?;
    }
    for (i, (_, points)) in routes.iter().enumerate() {
        let series = chart.draw_series(LineSeries::new(points.iter().map(|p| (p[0], p[1])), ROUTE.stroke_width(1)))?;
        if i == 0 {
            series.label("planned routes").legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], ROUTE));
        }
    }
    if !waypoints.is_empty() {
        chart
            .draw_series(waypoints.iter().map(|p| Cross::new((p[0], p[1]), 6, BLUE.stroke_width(2))))?
            .label("waypoints")
            .legend(|(x, y)| Cross::new((x + 10, y), 5, BLUE.stroke_width(2)));
    }
    for (name, points, colour) in [("truth", &data.truth, TRUTH), ("estimate", &data.estimate, ESTIMATE)] {
        if points.is_empty() {
            continue;
        }
        chart
            .draw_series(LineSeries::new(points.iter().map(|(_, p)| (p[0], p[1])), colour.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
    }
    if !data.goals.is_empty() {
        chart
            .draw_series(data.goals.iter().map(|p| Circle::new((p[0], p[1]), 7, GOAL.stroke_width(3))))?
            .label("goal")
            .legend(|(x, y)| Circle::new((x + 10, y), 5, GOAL.stroke_width(3)));
    }
    if !data.reroutes.is_empty() {
        chart
            .draw_series(data.reroutes.iter().map(|p| TriangleMarker::new((p[0], p[1]), 8, REROUTE.filled())))?
            .label("re-routed here")
            .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, REROUTE.filled()));
    }
    if !data.faults.is_empty() {
        chart
            .draw_series(data.faults.iter().map(|(p, _)| Cross::new((p[0], p[1]), 8, FAULT.stroke_width(3))))?
            .label(fault_label(&data.faults))
            .legend(|(x, y)| Cross::new((x + 10, y), 6, FAULT.stroke_width(3)));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.85)).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}

/// The legend of the fault marks: the kinds of fault there were.
fn fault_label(faults: &[([f64; 2], vap_record::truth::FaultKind)]) -> String {
    let mut kinds: Vec<&str> = faults.iter().map(|(_, k)| k.name()).collect();
    kinds.sort_unstable();
    kinds.dedup();
    format!("fault (truth): {}", kinds.join(", "))
}

/// A campaign's picture of one run (`vap campaign`'s `mission-NN.png`): the Earth
/// station's hillshade around the planned routes, the true track, the goal and
/// the points where the rover re-routed.
pub fn draw_campaign_map(run_dir: &Path, png: &Path) -> anyhow::Result<()> {
    let data = read_run(run_dir)?;
    crate::plot::register_plot_font()?;
    draw_map(png, &data, &waypoints(&data.earth), &routes(&data.earth), true)
        .map_err(|e| anyhow::anyhow!("drawing {}: {e}", png.display()))
}

fn draw_link(path: &Path, link: &[LinkRecord]) -> DrawResult {
    let mut records: Vec<&LinkRecord> = link.iter().filter(|r| r.sent_s.is_some()).collect();
    records.sort_by(|a, b| a.sent_s.unwrap_or(0.0).total_cmp(&b.sent_s.unwrap_or(0.0)));
    let t_max = records
        .iter()
        .map(|r| r.delivered_s.or(r.tx_end_s).unwrap_or(0.0).max(r.sent_s.unwrap_or(0.0) + r.light_time_s))
        .fold(1.0, f64::max);
    let n = records.len().max(1) as f64;
    let root = BitMapBackend::new(path, (1000, 620)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .margin(20)
        .caption("The link: each message from sending to delivery", ("sans-serif", 22))
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max * 1.02, -0.5..n - 0.5)?;
    chart
        .configure_mesh()
        .x_desc("mission time (s)")
        .y_desc("message, in order of sending")
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    let colour = |r: &LinkRecord| match (r.direction, r.channel) {
        (Direction::Uplink, _) => UPLINK,
        (_, vap_record::Channel::Orbiter) => RELAY,
        _ => DOWNLINK,
    };
    // The light time: the earliest a message can arrive.
    chart.draw_series(records.iter().enumerate().map(|(i, r)| {
        let sent = r.sent_s.unwrap_or(0.0);
        PathElement::new(vec![(sent, i as f64), (sent + r.light_time_s, i as f64)], RGBColor(200, 200, 200))
    }))?;
    for (label, want) in [("uplink", UPLINK), ("downlink", DOWNLINK), ("orbiter relay", RELAY)] {
        let series: Vec<(usize, &&LinkRecord)> =
            records.iter().enumerate().filter(|(_, r)| colour(r) == want).collect();
        if series.is_empty() {
            continue;
        }
        chart
            .draw_series(series.iter().filter(|(_, r)| r.delivered_s.is_some()).map(|(i, r)| {
                let (sent, delivered) = (r.sent_s.unwrap_or(0.0), r.delivered_s.unwrap_or(0.0));
                PathElement::new(vec![(sent, *i as f64), (delivered, *i as f64)], want.stroke_width(2))
            }))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], want.stroke_width(2)));
        chart.draw_series(
            series
                .iter()
                .filter(|(_, r)| r.delivered_s.is_some())
                .map(|(i, r)| Circle::new((r.delivered_s.unwrap_or(0.0), *i as f64), 2, want.filled())),
        )?;
    }
    let lost: Vec<(f64, f64)> = records
        .iter()
        .enumerate()
        .filter(|(_, r)| r.dropped.is_some())
        .map(|(i, r)| (r.sent_s.unwrap_or(0.0), i as f64))
        .collect();
    if !lost.is_empty() {
        chart
            .draw_series(lost.iter().map(|&p| Cross::new(p, 5, RED.stroke_width(2))))?
            .label("not delivered")
            .legend(|(x, y)| Cross::new((x + 10, y), 5, RED.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

fn draw_localisation(path: &Path, errors: &[(f64, f64)]) -> DrawResult {
    let chart = OverTime {
        caption: "Localisation: the rover's estimate against the truth",
        y_desc: "position error (m)",
        y_label_px: 60,
        y_floor: 0.05,
        line: true,
    };
    chart.draw(path, errors)
}

fn draw_perception(path: &Path, looks: &[(f64, u32)]) -> DrawResult {
    let points: Vec<(f64, f64)> = looks.iter().map(|&(t, n)| (t, f64::from(n))).collect();
    let chart = OverTime {
        caption: "Perception: the fused local map's known posts after each look",
        y_desc: "known posts (5 cm)",
        y_label_px: 70,
        y_floor: 1.0,
        line: false,
    };
    chart.draw(path, &points)
}

/// A quantity against mission time: a dot per value (joined by a line when `line`), the
/// y axis from 0 to the largest value or `y_floor`.
struct OverTime {
    caption: &'static str,
    y_desc: &'static str,
    y_label_px: u32,
    y_floor: f64,
    line: bool,
}

impl OverTime {
    fn draw(&self, path: &Path, points: &[(f64, f64)]) -> DrawResult {
        let t_max = points.iter().map(|p| p.0).fold(1.0, f64::max);
        let y_max = points.iter().map(|p| p.1).fold(self.y_floor, f64::max);
        let root = BitMapBackend::new(path, (900, 480)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(20)
            .caption(self.caption, ("sans-serif", 22))
            .x_label_area_size(40)
            .y_label_area_size(self.y_label_px)
            .build_cartesian_2d(0.0..t_max * 1.02, 0.0..y_max * 1.1)?;
        chart
            .configure_mesh()
            .x_desc("mission time (s)")
            .y_desc(self.y_desc)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        if self.line {
            chart.draw_series(LineSeries::new(points.iter().copied(), ESTIMATE.stroke_width(2)))?;
        }
        chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, ESTIMATE.filled())))?;
        root.present()?;
        Ok(())
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// The report's HTML: the run's figures and the plots (by file name, beside it).
fn html(data: &RunData, plots: &[(&str, &str)], skipped: &[String], errors: &[(f64, f64)]) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>VAP run report: {name}</title>\
         <style>body{{font-family:sans-serif;max-width:1040px;margin:2em auto;color:#222}}\
         table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:left}}\
         img{{max-width:100%;border:1px solid #ddd}}</style></head><body>\n<h1>VAP run report: {name}</h1>\n",
        name = escape(&data.name)
    );
    let end = data.earth.iter().rev().find_map(|r| match r {
        EarthRecord::End { result, map, at_s, .. } => Some((result, map, at_s)),
        _ => None,
    });
    h.push_str("<table>\n");
    let mut row = |k: &str, v: String| {
        let _ = writeln!(h, "<tr><th>{}</th><td>{}</td></tr>", escape(k), escape(&v));
    };
    match end {
        Some((result, map, at_s)) => {
            row("outcome", serde_json::to_string(result).unwrap_or_default());
            row("site map on Earth", map.name().to_string());
            row("Earth station stopped", format!("T+{at_s:.0} s"));
        }
        None => row("outcome", "the Earth station wrote no end record".into()),
    }
    for d in [Direction::Uplink, Direction::Downlink] {
        let recs: Vec<&LinkRecord> = data.link.iter().filter(|r| r.direction == d).collect();
        let delivered = recs.iter().filter(|r| r.delivered_s.is_some()).count();
        let bytes: u64 = recs.iter().map(|r| r.bytes).sum();
        row(&format!("{d}"), format!("{} messages ({bytes} bytes), {delivered} delivered", recs.len()));
    }
    let upload = LinkKind::Message(MessageKind::TeleprogramUpload);
    if let Some(up) = data.link.iter().find(|r| r.kind == upload && r.delivered_s.is_some()) {
        row(
            "teleprogram",
            format!(
                "sent T+{:.1} s, on board T+{:.1} s (light time {:.0} s)",
                up.sent_s.unwrap_or(0.0),
                up.delivered_s.unwrap_or(0.0),
                up.light_time_s
            ),
        );
    }
    if let Some(e) = data.evaluation.as_ref().and_then(|e| e.map.as_ref()) {
        row(
            "map against the truth",
            format!(
                "RMSE {:.3} m, median |error| {:.3} m, p95 {:.3} m, bias {:+.3} m, {:.1} % valid",
                e.rmse_m,
                e.median_abs_m,
                e.p95_abs_m,
                e.bias_m,
                100.0 * e.valid_fraction
            ),
        );
    }
    if let Some(last) = errors.last() {
        let max = errors.iter().map(|e| e.1).fold(0.0, f64::max);
        row("localisation error", format!("{:.3} m at the end (T+{:.0} s), at most {max:.3} m", last.1, last.0));
    }
    row("recording", format!("{} messages in mission.mcap", data.recorded_messages));
    if let Some(note) = &data.recording_note {
        row("recording note", note.clone());
    }
    h.push_str("</table>\n");
    for (file, title) in plots {
        let _ = writeln!(h, "<h2>{}</h2>\n<p><img src=\"{file}\" alt=\"{}\"></p>", escape(title), escape(title));
    }
    if !skipped.is_empty() {
        h.push_str("<h2>Not plotted</h2>\n<ul>\n");
        for s in skipped {
            let _ = writeln!(h, "<li>{}</li>", escape(s));
        }
        h.push_str("</ul>\n");
    }
    h.push_str("</body></html>\n");
    h
}

/// Writes `report.html` and its plots into `run_dir`.
pub fn write_report(run_dir: &Path) -> anyhow::Result<ReportOutput> {
    let data = read_run(run_dir)?;
    crate::plot::register_plot_font()?;
    let mut plots: Vec<(&str, &str)> = Vec::new();
    let mut skipped = Vec::new();
    let draw = |file: &str, f: &dyn Fn(&Path) -> DrawResult| -> anyhow::Result<()> {
        let path = run_dir.join(file);
        f(&path).map_err(|e| anyhow::anyhow!("drawing {}: {e}", path.display()))
    };
    let waypoints = waypoints(&data.earth);
    let routes = routes(&data.earth);
    draw("report-map.png", &|p| draw_map(p, &data, &waypoints, &routes, false))?;
    plots.push(("report-map.png", "The site and the rover's track"));
    if !(data.truth.is_empty() && data.estimate.is_empty()) {
        draw("report-track.png", &|p| draw_map(p, &data, &waypoints, &routes, true))?;
        plots.push(("report-track.png", "The rover's track, closer"));
    }
    if data.link.is_empty() {
        skipped.push("the link timeline: no link records".to_string());
    } else {
        draw("report-link.png", &|p| draw_link(p, &data.link))?;
        plots.push(("report-link.png", "The link timeline (grey: the light time after sending)"));
    }
    let errors = localisation_error(&data.estimate, &data.truth);
    if errors.is_empty() {
        skipped.push("localisation error: the run holds no true track and estimate to compare".to_string());
    } else {
        draw("report-localisation.png", &|p| draw_localisation(p, &errors))?;
        plots.push(("report-localisation.png", "Localisation error over time"));
    }
    let looks = perception_per_stop(&data.earth);
    if looks.is_empty() {
        skipped.push(
            "perception densities per stop: the rover did not look (blind, or no Perceived event came down)"
                .to_string(),
        );
    } else {
        draw("report-perception.png", &|p| draw_perception(p, &looks))?;
        plots.push(("report-perception.png", "Perception density per stop (known posts of the local map)"));
    }
    let html_path = run_dir.join("report.html");
    std::fs::write(&html_path, html(&data, &plots, &skipped, &errors))
        .with_context(|| format!("writing {}", html_path.display()))?;
    Ok(ReportOutput { html: html_path, plots: plots.iter().map(|(f, _)| run_dir.join(f)).collect(), skipped })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_error_is_against_the_truth_interpolated_at_the_estimates_time() {
        let s = MissionTime::from_secs_f64;
        let truth = vec![(s(0.0), [0.0, 0.0]), (s(10.0), [10.0, 0.0])];
        let estimate = vec![(s(5.0), [5.0, 1.0]), (s(20.0), [0.0, 0.0])];
        let e = localisation_error(&estimate, &truth);
        assert_eq!(e.len(), 1, "outside the truth's span: no error");
        assert!((e[0].0 - 5.0).abs() < 1e-12 && (e[0].1 - 1.0).abs() < 1e-12, "{e:?}");
        assert!(localisation_error(&estimate, &truth[..1]).is_empty());
    }

    #[test]
    fn a_folder_that_is_not_a_run_and_a_damaged_record_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let e = write_report(&dir.path().join("nothing")).unwrap_err();
        assert!(format!("{e:#}").contains("is not a run folder"), "{e:#}");
        std::fs::write(dir.path().join("scenario.toml"), vap_config::Scenario::default_scenario().to_toml_string())
            .unwrap();
        std::fs::write(dir.path().join(vap_record::LINK_RECORDS), "{\"direction\": \"up\"}\n").unwrap();
        let e = write_report(dir.path()).unwrap_err();
        assert!(format!("{e:#}").contains("link-records.jsonl: line 1"), "{e:#}");
        // No records at all: a report still, with what is missing said.
        std::fs::remove_file(dir.path().join(vap_record::LINK_RECORDS)).unwrap();
        let out = write_report(dir.path()).unwrap();
        let html = std::fs::read_to_string(&out.html).unwrap();
        assert!(html.contains("no link records") && html.contains("no mission.mcap"), "{html}");
        assert!(out.plots.iter().all(|p| p.exists()) && out.plots.len() == 1);
    }
}
