//! `truth-track.csv` in the run folder: the rover's true pose at every truth
//! message (`vap/mars/eval/pose`, each `world.truth_period_s` and at each new
//! fault), for the launcher's evaluation against the truth. orbiter-sim is the
//! simulated Mars, so writing its own truth is its business; no segment reads
//! this file.
//!
//! Columns: `t_s` (mission seconds), `x_m`, `y_m`, `z_m` (site frame), `roll_deg`,
//! `pitch_deg`, `yaw_deg`, `slip`, `travelled_m`.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use vap_clock::MissionTime;
use vap_protocol::Message;

/// The header line of the file.
pub const HEADER: &str = "t_s,x_m,y_m,z_m,roll_deg,pitch_deg,yaw_deg,slip,travelled_m";

/// Appends the true poses to the track file.
#[derive(Debug)]
pub struct TruthTrack {
    path: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
    lines: u64,
}

impl TruthTrack {
    /// Creates (truncates) the file and writes its header.
    pub fn create(path: &Path) -> anyhow::Result<TruthTrack> {
        let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut t = TruthTrack { path: path.to_path_buf(), out: std::io::BufWriter::new(f), lines: 0 };
        writeln!(t.out, "{HEADER}").with_context(|| format!("writing {}", t.path.display()))?;
        Ok(t)
    }

    /// Records `body` if it is a true pose (anything else is ignored).
    pub fn record(&mut self, at: MissionTime, body: &Message) -> anyhow::Result<()> {
        let Message::TruthPose { world_from_rover: p, slip, travelled_m, .. } = body else { return Ok(()) };
        writeln!(
            self.out,
            "{:.3},{:.4},{:.4},{:.4},{:.3},{:.3},{:.3},{:.4},{:.4}",
            at.as_secs_f64(),
            p.x_m,
            p.y_m,
            p.z_m,
            p.roll_rad.to_degrees(),
            p.pitch_rad.to_degrees(),
            p.yaw_rad.to_degrees(),
            slip,
            travelled_m
        )
        .with_context(|| format!("writing {}", self.path.display()))?;
        self.lines += 1;
        // A run killed mid-way keeps all but the last minute or so.
        if self.lines.is_multiple_of(64) {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes out what is buffered.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.out.flush().with_context(|| format!("writing {}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vap_protocol::hardware::Pose3;

    #[test]
    fn only_true_poses_are_written_one_line_each() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("truth-track.csv");
        let mut t = TruthTrack::create(&path).unwrap();
        let pose = Pose3 {
            x_m: 1.5,
            y_m: -2.0,
            z_m: 0.25,
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: std::f64::consts::FRAC_PI_2,
        };
        t.record(
            MissionTime::from_secs_f64(2.0),
            &Message::TruthPose { world_from_rover: pose, slip: 0.1, travelled_m: 3.0, fault: None },
        )
        .unwrap();
        t.record(
            MissionTime::from_secs_f64(3.0),
            &Message::Heartbeat { node: vap_protocol::Node::Rover, started: MissionTime(0) },
        )
        .unwrap();
        t.flush().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, format!("{HEADER}\n2.000,1.5000,-2.0000,0.2500,0.000,0.000,90.000,0.1000,3.0000\n"));
    }
}
