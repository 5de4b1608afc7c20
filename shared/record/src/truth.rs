//! `truth-track.csv`: the rover's true pose at every truth message of the
//! simulator (`vap/mars/eval/pose`, each `world.truth_period_s` and at each new
//! fault), written by orbiter-sim (the simulated Mars) for the launcher's
//! evaluation against the truth; no segment reads it.
//!
//! Columns: `t_s` (mission seconds), `x_m`, `y_m`, `z_m` (site frame),
//! `roll_deg`, `pitch_deg`, `yaw_deg`, `slip`, `travelled_m` (truly travelled
//! since power-on), `fault` (empty, or the chassis' fault while it is stopped on
//! one: `tip_over`, `belly_contact`, `out_of_site`).

use std::io::Write as _;
use std::path::{Path, PathBuf};

use vap_protocol::Message;
use vap_protocol::hardware::HardwareFault;

use crate::RecordError;

/// The file name in a run folder.
pub const TRUTH_TRACK: &str = "truth-track.csv";
/// The header line of the file.
pub const HEADER: &str = "t_s,x_m,y_m,z_m,roll_deg,pitch_deg,yaw_deg,slip,travelled_m,fault";

/// A fault of the chassis, as the truth names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum FaultKind {
    /// The pose would tip beyond the chassis' limits.
    TipOver,
    /// A rock under the belly pan, taller than the clearance: a hazard contact.
    BellyContact,
    /// The move would leave the site.
    OutOfSite,
}

impl FaultKind {
    /// Every kind.
    pub const ALL: [FaultKind; 3] = [FaultKind::TipOver, FaultKind::BellyContact, FaultKind::OutOfSite];

    /// The kind of a chassis fault.
    pub fn of(f: &HardwareFault) -> FaultKind {
        match f {
            HardwareFault::TipOver { .. } => FaultKind::TipOver,
            HardwareFault::BellyContact { .. } => FaultKind::BellyContact,
            HardwareFault::OutOfSite => FaultKind::OutOfSite,
        }
    }

    /// Its name in the file.
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::TipOver => "tip_over",
            FaultKind::BellyContact => "belly_contact",
            FaultKind::OutOfSite => "out_of_site",
        }
    }
}

/// One line of the file.
#[derive(Clone, Debug, PartialEq)]
pub struct TruthRow {
    /// Mission seconds.
    pub t_s: f64,
    /// Site frame, metres.
    pub x_m: f64,
    /// Site frame, metres.
    pub y_m: f64,
    /// Site frame, metres.
    pub z_m: f64,
    /// Degrees.
    pub roll_deg: f64,
    /// Degrees.
    pub pitch_deg: f64,
    /// Degrees.
    pub yaw_deg: f64,
    /// Wheel slip of the last step.
    pub slip: f64,
    /// Truly travelled since power-on, metres.
    pub travelled_m: f64,
    /// The fault the chassis is stopped on, if any.
    pub fault: Option<FaultKind>,
}

impl TruthRow {
    /// The row of a true pose message at mission seconds `t_s` (None for any other message).
    pub fn of_message(t_s: f64, body: &Message) -> Option<TruthRow> {
        let Message::TruthPose { world_from_rover: p, slip, travelled_m, fault } = body else { return None };
        Some(TruthRow {
            t_s,
            x_m: p.x_m,
            y_m: p.y_m,
            z_m: p.z_m,
            roll_deg: p.roll_rad.to_degrees(),
            pitch_deg: p.pitch_rad.to_degrees(),
            yaw_deg: p.yaw_rad.to_degrees(),
            slip: *slip,
            travelled_m: *travelled_m,
            fault: fault.as_ref().map(FaultKind::of),
        })
    }

    /// The line (without its newline).
    pub fn to_line(&self) -> String {
        format!(
            "{:.3},{:.4},{:.4},{:.4},{:.3},{:.3},{:.3},{:.4},{:.4},{}",
            self.t_s,
            self.x_m,
            self.y_m,
            self.z_m,
            self.roll_deg,
            self.pitch_deg,
            self.yaw_deg,
            self.slip,
            self.travelled_m,
            self.fault.map_or("", FaultKind::name)
        )
    }

    /// Parses a line; the error says what is wrong.
    pub fn parse(line: &str) -> Result<TruthRow, String> {
        let cols: Vec<&str> = line.split(',').collect();
        if cols.len() != 10 {
            return Err(format!("{} columns, not 10", cols.len()));
        }
        let mut v = [0.0; 9];
        for (i, c) in cols[..9].iter().enumerate() {
            v[i] = c.parse::<f64>().map_err(|_| format!("column {} is not a number: {c:?}", i + 1))?;
        }
        let fault = match cols[9] {
            "" => None,
            name => Some(
                FaultKind::ALL
                    .into_iter()
                    .find(|k| k.name() == name)
                    .ok_or_else(|| format!("unknown fault {name:?}"))?,
            ),
        };
        let [t_s, x_m, y_m, z_m, roll_deg, pitch_deg, yaw_deg, slip, travelled_m] = v;
        Ok(TruthRow { t_s, x_m, y_m, z_m, roll_deg, pitch_deg, yaw_deg, slip, travelled_m, fault })
    }
}

/// Appends true poses to the file.
#[derive(Debug)]
pub struct TruthTrackWriter {
    path: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
    lines: u64,
}

impl TruthTrackWriter {
    /// Creates (truncates) the file and writes its header.
    pub fn create(path: &Path) -> Result<TruthTrackWriter, RecordError> {
        let io = |source| RecordError::Io { path: path.to_path_buf(), source };
        let f = std::fs::File::create(path).map_err(io)?;
        let mut t = TruthTrackWriter { path: path.to_path_buf(), out: std::io::BufWriter::new(f), lines: 0 };
        writeln!(t.out, "{HEADER}").map_err(io)?;
        Ok(t)
    }

    /// Appends `body` at mission seconds `t_s` if it is a true pose (anything else is
    /// ignored); flushed every 64 lines, so a run killed mid-way keeps all but the
    /// last minute or so.
    pub fn record(&mut self, t_s: f64, body: &Message) -> Result<(), RecordError> {
        let Some(row) = TruthRow::of_message(t_s, body) else { return Ok(()) };
        writeln!(self.out, "{}", row.to_line())
            .map_err(|source| RecordError::Io { path: self.path.clone(), source })?;
        self.lines += 1;
        if self.lines.is_multiple_of(64) {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes out what is buffered.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.out.flush().map_err(|source| RecordError::Io { path: self.path.clone(), source })
    }
}

/// Every row of a `truth-track.csv`, strictly: a line that is not a row is an
/// error naming the file and the line. A run killed mid-line leaves a last line
/// without its newline: not a row yet, left out. A missing file is no rows.
pub fn read_truth_track(path: &Path) -> Result<Vec<TruthRow>, RecordError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => return Err(RecordError::Io { path: path.to_path_buf(), source }),
    };
    let complete = if text.ends_with('\n') { text.as_str() } else { text.rsplit_once('\n').map_or("", |(a, _)| a) };
    let mut out = Vec::new();
    for (n, line) in complete.lines().enumerate() {
        if n == 0 {
            if line != HEADER {
                return Err(RecordError::Csv {
                    path: path.to_path_buf(),
                    line: 1,
                    reason: format!("not the truth track's header {HEADER:?}"),
                });
            }
            continue;
        }
        let row = TruthRow::parse(line).map_err(|reason| RecordError::Csv {
            path: path.to_path_buf(),
            line: n + 1,
            reason: format!("not a truth pose ({reason}): {line:?}"),
        })?;
        out.push(row);
    }
    Ok(out)
}

/// The start of each fault episode of a track: the rows where the chassis goes
/// from no fault (or another one) to a fault.
pub fn fault_onsets(rows: &[TruthRow]) -> Vec<&TruthRow> {
    let mut last = None;
    let mut out = Vec::new();
    for r in rows {
        if r.fault.is_some() && r.fault != last {
            out.push(r);
        }
        last = r.fault;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_protocol::hardware::{BodyAlong, BodySide, Pose3};

    #[test]
    fn true_poses_are_written_one_line_each_and_read_back_with_their_faults() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(TRUTH_TRACK);
        let mut t = TruthTrackWriter::create(&path).unwrap();
        let pose = Pose3 {
            x_m: 1.5,
            y_m: -2.0,
            z_m: 0.25,
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: std::f64::consts::FRAC_PI_2,
        };
        let contact = HardwareFault::BellyContact {
            along: BodyAlong::Front,
            side: BodySide::Centre,
            commanded_speed_mps: 0.1,
            commanded_turn_rate_radps: 0.0,
        };
        let at = |fault: Option<HardwareFault>| Message::TruthPose {
            world_from_rover: pose,
            slip: 0.1,
            travelled_m: 3.0,
            fault,
        };
        t.record(2.0, &at(None)).unwrap();
        t.record(2.5, &Message::Heartbeat { node: vap_protocol::Node::Rover, started: vap_clock::MissionTime(0) })
            .unwrap();
        t.record(3.0, &at(Some(contact.clone()))).unwrap();
        t.record(4.0, &at(Some(contact))).unwrap();
        t.flush().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.starts_with(&format!("{HEADER}\n2.000,1.5000,-2.0000,0.2500,0.000,0.000,90.000,0.1000,3.0000,\n")),
            "{text}"
        );
        let rows = read_truth_track(&path).unwrap();
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[1].fault, Some(FaultKind::BellyContact));
        assert_eq!(fault_onsets(&rows).len(), 1, "one episode, two rows");
        // Cut mid-line: the partial line is left out; a damaged line is an error naming it.
        std::fs::write(&path, format!("{text}5.0,1.0")).unwrap();
        assert_eq!(read_truth_track(&path).unwrap().len(), 3);
        std::fs::write(&path, format!("{text}5.0,1.0\n")).unwrap();
        let e = read_truth_track(&path).unwrap_err().to_string();
        assert!(e.contains("line 5") && e.contains("not a truth pose"), "{e}");
        assert!(read_truth_track(&dir.path().join("none.csv")).unwrap().is_empty());
    }
}
