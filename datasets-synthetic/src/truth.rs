//! Ground-truth files: `matchmove.chan`, `matchmove.json` and `artist_matchmove.chan`
//! (formats in docs/shoot.md; units, axes and rotation order in docs/conventions.md,
//! "Synthetic shoots"). The readers and writers are `facesolve::report::track`'s; this module
//! only builds the frames and the artist's error.

use std::path::Path;

use facesolve::report::track::{ChanNumbers, Matchmove, Track, TrackFrame, write_chan_with};
use facesolve::rig::{EulerXyz, Pose, RigParams, Weights};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::SynthError;

/// The ground truth's `.chan` numbers: nine decimals (a nanometre, a nano-degree).
pub const CHAN_NUMBERS: ChanNumbers = ChanNumbers::Decimals(9);

/// One frame of `matchmove.json`: every field set. `flags` are (occluded, fast turn, relit).
pub fn truth_frame(p: &RigParams, names: &[String], flags: (bool, bool, bool)) -> TrackFrame {
    TrackFrame {
        pose: p.pose,
        jaw: Some(p.jaw),
        weights: Some(
            names
                .iter()
                .cloned()
                .zip(p.weights.0.iter().copied())
                .collect(),
        ),
        occluded: Some(flags.0),
        fast_turn: Some(flags.1),
        relit: Some(flags.2),
    }
}

/// The rig parameters of a ground-truth frame (no jaw or weights: neutral).
pub fn truth_params(f: &TrackFrame) -> RigParams {
    RigParams {
        pose: f.pose,
        jaw: f.jaw.unwrap_or_default(),
        weights: Weights(f.weights.iter().flatten().map(|w| w.1).collect()),
    }
}

/// Reads a shoot's `matchmove.json`.
pub fn read_truth(path: &Path) -> Result<Matchmove, SynthError> {
    Ok(Matchmove::read(path)?)
}

/// Writes a ground-truth `.chan` (nine decimals).
pub fn write_chan(path: &Path, track: &Track) -> Result<(), SynthError> {
    Ok(write_chan_with(path, track, CHAN_NUMBERS)?)
}

/// Hand-tracking style error: a slow drift (a few mm, under a degree) plus per-frame jitter.
/// The result holds head poses only, as a `.chan` does.
pub fn artist_track(truth: &Track, fps: f64, seed: u64) -> Track {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xA271_57A7);
    let mut slow = || {
        let f = 0.05 + 0.25 * rng.random::<f64>();
        let ph = std::f64::consts::TAU * rng.random::<f64>();
        (f, ph)
    };
    let drift: Vec<(f64, f64)> = (0..6).map(|_| slow()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0717_7E12);
    let mut gauss = || {
        let u1: f64 = rng.random::<f64>().max(1e-12);
        let u2: f64 = rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    let first = truth.frames.keys().next().copied().unwrap_or(0);
    let frames = (truth.frames.iter())
        .map(|(f, tf)| {
            let p = &tf.pose;
            let t = (*f - first) as f64 / fps;
            let d = |k: usize| (std::f64::consts::TAU * drift[k].0 * t + drift[k].1).sin();
            let dt = Vector3::new(0.003 * d(0), 0.003 * d(1), 0.006 * d(2))
                + Vector3::new(gauss(), gauss(), gauss()) * 0.0005;
            let dr = Vector3::new(0.5 * d(3), 0.5 * d(4), 0.3 * d(5)).map(f64::to_radians)
                + Vector3::new(gauss(), gauss(), gauss()) * 0.1f64.to_radians();
            let r = p.rotation.as_array();
            let pose = Pose {
                rotation: EulerXyz::new(r[0] + dr.x, r[1] + dr.y, r[2] + dr.z),
                translation: p.translation + dt,
            };
            (*f, TrackFrame::pose_only(pose))
        })
        .collect();
    Track {
        source: truth.source.clone(),
        frames,
    }
}

#[cfg(test)]
mod tests {
    use facesolve::report::track::read_chan;

    use super::*;

    #[test]
    fn chan_round_trips_and_artist_error_is_small_but_nonzero() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.chan");
        let truth = Track {
            source: p.clone(),
            frames: (1..=30)
                .map(|f| {
                    let pose = Pose {
                        rotation: EulerXyz::new(3.0, 0.1 * f as f64 / 30.0, -0.05),
                        translation: Vector3::new(0.01, -0.02, 0.9),
                    };
                    (f, TrackFrame::pose_only(pose))
                })
                .collect(),
        };
        write_chan(&p, &truth).unwrap();
        let back = read_chan(&p).unwrap();
        assert_eq!(back.frames.len(), 30);
        for ((fa, a), (fb, b)) in truth.frames.iter().zip(&back.frames) {
            assert_eq!(fa, fb);
            assert!((a.pose.translation - b.pose.translation).norm() < 1e-8);
            assert!((a.pose.matrix() - b.pose.matrix()).norm() < 1e-8);
        }
        let art = artist_track(&truth, 24.0, 5);
        let mut max_t: f64 = 0.0;
        for (a, b) in truth.frames.values().zip(art.frames.values()) {
            let e = (a.pose.translation - b.pose.translation).norm();
            max_t = max_t.max(e);
            assert!(e < 0.02, "{e}");
        }
        assert!(max_t > 1e-4, "{max_t}");
        std::fs::write(&p, "1 2 3\n").unwrap();
        let e = read_chan(&p).unwrap_err().to_string();
        assert!(e.contains("m.chan") && e.contains("line 1"), "{e}");
    }

    #[test]
    fn truth_frames_give_back_their_parameters() {
        let mut p = RigParams::default();
        p.pose.translation = Vector3::new(0.0, 0.01, 0.8);
        p.jaw.rotation = EulerXyz::new(0.2, 0.0, 0.0);
        p.weights = Weights(vec![0.25, 0.5]);
        let names = ["a".to_string(), "b".to_string()];
        let f = truth_frame(&p, &names, (true, false, true));
        assert_eq!(truth_params(&f), p);
        assert_eq!(
            (f.occluded, f.fast_turn, f.relit),
            (Some(true), Some(false), Some(true))
        );
    }
}
