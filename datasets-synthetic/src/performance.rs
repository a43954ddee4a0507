//! The actor's seeded performance: head motion, speech-like jaw and mouth, blinks, and the
//! events (occlusion, a fast head turn, a lighting change). Everything is a smooth function of
//! time so the motion-blur samples between frames are consistent with the frames.

use facesolve::rig::{EulerXyz, JawPose, Pose, RigParams, Weights};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A sum of sinusoids with seeded frequencies and phases, normalised to peak at most 1.
#[derive(Clone, Debug)]
struct Wiggle {
    terms: Vec<(f64, f64, f64)>,
}

impl Wiggle {
    fn new(rng: &mut ChaCha8Rng, lo_hz: f64, hi_hz: f64, n: usize) -> Self {
        let mut terms: Vec<(f64, f64, f64)> = (0..n)
            .map(|_| {
                let f = lo_hz + (hi_hz - lo_hz) * rng.random::<f64>();
                let ph = std::f64::consts::TAU * rng.random::<f64>();
                let a = 0.5 + rng.random::<f64>();
                (a, f, ph)
            })
            .collect();
        let sum: f64 = terms.iter().map(|t| t.0).sum();
        for t in &mut terms {
            t.0 /= sum;
        }
        Self { terms }
    }

    fn at(&self, t: f64) -> f64 {
        self.terms
            .iter()
            .map(|(a, f, ph)| a * (std::f64::consts::TAU * f * t + ph).sin())
            .sum()
    }
}

/// Per-frame flags of the events.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameEvents {
    /// A hand covers the lower face.
    pub occluded: bool,
    /// Inside the fast head turn.
    pub fast_turn: bool,
    /// The second lighting set-up is active.
    pub relit: bool,
}

/// The performance over `[first, last]` (frame numbers; time `t = (frame - first) / fps`).
#[derive(Clone, Debug)]
pub struct Performance {
    pub fps: f64,
    pub first: i64,
    pub last: i64,
    /// Head pose offset in the staging frame about the rest pose.
    head: [Wiggle; 6],
    jaw: Wiggle,
    syllable: Wiggle,
    shapes: Vec<(usize, Wiggle, f64)>,
    blink_l: usize,
    blink_r: usize,
    blinks: Vec<f64>,
    /// Frames `[a, b]` of the occlusion, the turn, and the first relit frame.
    pub occlusion: (i64, i64),
    pub turn: (i64, i64),
    turn_yaw: f64,
    pub relight_from: i64,
    rest_distance: f64,
}

/// Limits of the head motion (issue 6): degrees and metres about the rest pose.
pub const MAX_YAW_DEG: f64 = 30.0;
pub const MAX_PITCH_DEG: f64 = 15.0;
pub const MAX_ROLL_DEG: f64 = 10.0;

impl Performance {
    pub fn new(
        seed: u64,
        first: i64,
        last: i64,
        fps: f64,
        rest_distance: f64,
        blendshape_names: &[String],
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9E37_79B9_7F4A_7C15);
        let head = [
            Wiggle::new(&mut rng, 0.08, 0.4, 3),
            Wiggle::new(&mut rng, 0.08, 0.4, 3),
            Wiggle::new(&mut rng, 0.08, 0.4, 3),
            Wiggle::new(&mut rng, 0.05, 0.3, 3),
            Wiggle::new(&mut rng, 0.05, 0.3, 3),
            Wiggle::new(&mut rng, 0.05, 0.3, 3),
        ];
        // Syllables come at 3-6 Hz in speech; the jaw follows a slower envelope.
        let jaw = Wiggle::new(&mut rng, 0.3, 1.2, 3);
        let syllable = Wiggle::new(&mut rng, 3.0, 5.5, 3);
        let idx = |n: &str| blendshape_names.iter().position(|b| b == n);
        let mouth = [
            ("smile_L", 0.5),
            ("smile_R", 0.5),
            ("pucker", 0.6),
            ("funnel", 0.5),
            ("upper_lip_up", 0.4),
            ("lower_lip_down", 0.5),
            ("lips_press", 0.4),
            ("stretch_L", 0.3),
            ("stretch_R", 0.3),
            ("brow_up", 0.5),
            ("brow_down_L", 0.3),
            ("brow_down_R", 0.3),
            ("cheek_puff", 0.2),
        ];
        let shapes = mouth
            .iter()
            .filter_map(|(n, amp)| idx(n).map(|i| (i, Wiggle::new(&mut rng, 0.4, 2.5, 2), *amp)))
            .collect();
        let n = (last - first + 1).max(1);
        let t_end = n as f64 / fps;
        // Blinks every 2-5 s, starting somewhere in the first second.
        let mut blinks = Vec::new();
        let mut t = rng.random::<f64>();
        while t < t_end {
            blinks.push(t);
            t += 2.0 + 3.0 * rng.random::<f64>();
        }
        // Events sit in fixed fractions of the range (seeded offsets), so short shoots get all.
        let frac = |rng: &mut ChaCha8Rng, lo: f64, hi: f64| {
            first + ((lo + (hi - lo) * rng.random::<f64>()) * (n - 1) as f64).round() as i64
        };
        let occ_start = frac(&mut rng, 0.15, 0.25);
        let occ_len = (n / 12).clamp(1, 4);
        let turn_start = frac(&mut rng, 0.45, 0.55);
        let turn_len = (n / 12).clamp(2, 4);
        let relight_from = frac(&mut rng, 0.7, 0.8);
        let side = if rng.random::<f64>() < 0.5 { -1.0 } else { 1.0 };
        let turn_yaw = side * 22f64.to_radians();
        Self {
            fps,
            first,
            last,
            head,
            jaw,
            syllable,
            shapes,
            blink_l: idx("blink_L").unwrap_or(usize::MAX),
            blink_r: idx("blink_R").unwrap_or(usize::MAX),
            blinks,
            occlusion: (occ_start, (occ_start + occ_len - 1).min(last)),
            turn: (turn_start, (turn_start + turn_len - 1).min(last)),
            turn_yaw,
            relight_from,
            rest_distance,
        }
    }

    fn time(&self, frame: f64) -> f64 {
        (frame - self.first as f64) / self.fps
    }

    pub fn events(&self, frame: i64) -> FrameEvents {
        FrameEvents {
            occluded: (self.occlusion.0..=self.occlusion.1).contains(&frame),
            fast_turn: (self.turn.0..=self.turn.1).contains(&frame),
            relit: frame >= self.relight_from,
        }
    }

    /// Head pose in the staging frame at a (fractional) frame.
    fn head_pose(&self, frame: f64) -> Pose {
        let t = self.time(frame);
        // The fast turn: a smoothstep of `turn_yaw` across the turn frames, kept afterwards
        // (the actor looks elsewhere), so it is a genuine fast motion, not a blip.
        let (a, b) = (self.turn.0 as f64 - 0.5, self.turn.1 as f64 + 0.5);
        let s = ((frame - a) / (b - a)).clamp(0.0, 1.0);
        let turn = self.turn_yaw * s * s * (3.0 - 2.0 * s);
        // Wiggle amplitudes leave headroom for the turn inside the +-30 degree yaw bound.
        let yaw = (self.head[1].at(t) * 0.2 * MAX_YAW_DEG.to_radians() + turn)
            .clamp(-MAX_YAW_DEG.to_radians(), MAX_YAW_DEG.to_radians());
        let pitch = self.head[0].at(t) * 0.9 * MAX_PITCH_DEG.to_radians();
        let roll = self.head[2].at(t) * 0.9 * MAX_ROLL_DEG.to_radians();
        let rest = Pose::facing_camera(self.rest_distance);
        // Rig axes: x left-right, y up, z forward. Pitch about rig x, yaw about rig y, roll about
        // rig z, applied in the rig frame before the rest pose flips it to face the cameras.
        let local = EulerXyz::new(pitch, yaw, roll).matrix();
        let r = rest.matrix() * local;
        let translation = rest.translation
            + Vector3::new(
                0.12 * self.head[3].at(t),
                0.06 * self.head[4].at(t),
                0.12 * self.head[5].at(t),
            );
        Pose {
            rotation: EulerXyz::from_matrix(&r),
            translation,
        }
    }

    /// The rig parameters at a fractional frame, head pose in the staging frame.
    pub fn params_staging(&self, frame: f64, num_blendshapes: usize) -> RigParams {
        let t = self.time(frame);
        let pose = self.head_pose(frame);
        // Speech: an envelope times a syllable rhythm, never negative (the jaw only opens).
        let env = 0.5 + 0.5 * self.jaw.at(t);
        let syl = 0.5 + 0.5 * self.syllable.at(t);
        let open = (env * syl).clamp(0.0, 1.0) * 14f64.to_radians();
        let jaw = JawPose {
            rotation: EulerXyz::new(open, 0.01 * self.syllable.at(t * 0.7), 0.0),
            translation: Vector3::new(0.0, 0.0, 0.002 * env),
        };
        let mut w = Weights::zeros(num_blendshapes);
        for (i, wig, amp) in &self.shapes {
            if *i < num_blendshapes {
                w.0[*i] = (amp * (0.5 + 0.5 * wig.at(t)) * env).clamp(0.0, 1.0);
            }
        }
        // A blink: closes in ~80 ms, opens in ~150 ms.
        let blink: f64 = self
            .blinks
            .iter()
            .map(|&b| {
                let d = t - b;
                if !(-0.08..=0.15).contains(&d) {
                    0.0
                } else if d < 0.0 {
                    1.0 + d / 0.08
                } else {
                    1.0 - d / 0.15
                }
            })
            .fold(0.0, f64::max);
        for i in [self.blink_l, self.blink_r] {
            if i < num_blendshapes {
                w.0[i] = blink;
            }
        }
        RigParams {
            pose,
            jaw,
            weights: w,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        ["smile_L", "pucker", "blink_L", "blink_R"]
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    #[test]
    fn motion_stays_inside_the_issue_bounds_and_is_seeded() {
        let p = Performance::new(7, 1, 240, 24.0, 0.9, &names());
        let rest = Pose::facing_camera(0.9).matrix();
        let mut max_t: f64 = 0.0;
        let mut max_yaw: f64 = 0.0;
        for f in 1..=240 {
            let q = p.params_staging(f as f64, 4);
            let local = EulerXyz::from_matrix(&(rest.transpose() * q.pose.matrix()));
            assert!(local.x.to_degrees().abs() <= MAX_PITCH_DEG + 1e-6);
            assert!(local.y.to_degrees().abs() <= MAX_YAW_DEG + 1e-6);
            assert!(local.z.to_degrees().abs() <= MAX_ROLL_DEG + 1e-6);
            max_yaw = max_yaw.max(local.y.to_degrees().abs());
            max_t = max_t.max((q.pose.translation - Vector3::new(0.0, 0.0, 0.9)).norm());
            assert!(q.jaw.rotation.x >= 0.0);
        }
        assert!(max_yaw > 15.0, "{max_yaw}");
        assert!(max_t > 0.05 && max_t < 0.3, "{max_t}");
        let again = Performance::new(7, 1, 240, 24.0, 0.9, &names());
        assert_eq!(p.params_staging(33.5, 4), again.params_staging(33.5, 4));
        let other = Performance::new(8, 1, 240, 24.0, 0.9, &names());
        assert_ne!(p.params_staging(33.5, 4), other.params_staging(33.5, 4));
    }

    #[test]
    fn events_happen_even_in_short_shoots() {
        let p = Performance::new(1, 1, 4, 24.0, 0.9, &names());
        let ev: Vec<_> = (1..=4).map(|f| p.events(f)).collect();
        assert!(ev.iter().any(|e| e.occluded));
        assert!(ev.iter().any(|e| e.fast_turn));
        assert!(ev.iter().any(|e| e.relit));
        assert!(ev.iter().any(|e| !e.occluded));
    }
}
