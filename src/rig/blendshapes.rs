//! The demo rig's procedural blendshapes and jaw weights, authored from semantic regions of the
//! canonical face mesh (src/rig/regions.rs). Each shape is a smooth displacement field anchored on
//! landmarks; docs/rig.md describes and pictures them. Sizes below are in centimetres (`CM`), the
//! mesh is in metres.

use nalgebra::Vector3;

use super::regions::*;

pub const CM: f64 = 0.01;

/// How far apart `lips_press` leaves the inner lip contours, and `blink` the lid contours
/// (metres): surfaces pressed exactly together cross each other (tested, see
/// `rig::demo::tests::no_expression_makes_surfaces_cross`).
pub const PRESS_GAP: f64 = 0.1 * CM;
pub const LID_GAP: f64 = 0.06 * CM;

/// Names of the demo blendshapes, in rig order.
pub const DEMO_SHAPES: [&str; 17] = [
    "smile_L",
    "smile_R",
    "frown_L",
    "frown_R",
    "stretch_L",
    "stretch_R",
    "pucker",
    "funnel",
    "upper_lip_up",
    "lower_lip_down",
    "lips_press",
    "brow_up",
    "brow_down_L",
    "brow_down_R",
    "blink_L",
    "blink_R",
    "cheek_puff",
];

pub fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// 1 at distance 0, 0 beyond `radius`, smooth in between.
fn falloff(d: f64, radius: f64) -> f64 {
    1.0 - smoothstep(0.0, radius, d)
}

/// The canonical face with the landmark contours the shapes are built from.
pub struct FaceGeometry<'a> {
    pub p: &'a [Vector3<f64>],
    upper_inner: Vec<Vector3<f64>>,
    lower_inner: Vec<Vector3<f64>>,
    lip_polygon: Vec<Vector3<f64>>,
}

fn contour(p: &[Vector3<f64>], idx: &[usize]) -> Vec<Vector3<f64>> {
    idx.iter().map(|&i| p[i]).collect()
}

/// Linear interpolation of a contour (sorted by increasing x) at `x`, clamped at its ends.
pub fn at_x(c: &[Vector3<f64>], x: f64) -> Vector3<f64> {
    if x <= c[0].x {
        return c[0];
    }
    for w in c.windows(2) {
        if x <= w[1].x {
            let t = (x - w[0].x) / (w[1].x - w[0].x).max(1e-12);
            return w[0] + (w[1] - w[0]) * t;
        }
    }
    *c.last().expect("non-empty contour")
}

impl<'a> FaceGeometry<'a> {
    pub fn new(p: &'a [Vector3<f64>]) -> Self {
        let mut lip_polygon = contour(p, &LIP_UPPER_OUTER);
        lip_polygon.extend(LIP_LOWER_OUTER[1..10].iter().rev().map(|&i| p[i]));
        Self {
            p,
            upper_inner: contour(p, &LIP_UPPER_INNER),
            lower_inner: contour(p, &LIP_LOWER_INNER),
            lip_polygon,
        }
    }

    /// Height of the lip parting line at `x` (mean of the inner contours), and half the gap.
    pub fn lip_line(&self, x: f64) -> (f64, f64) {
        let u = at_x(&self.upper_inner, x).y;
        let l = at_x(&self.lower_inner, x).y;
        (0.5 * (u + l), 0.5 * (u - l))
    }

    fn mouth_centre(&self) -> Vector3<f64> {
        0.5 * (self.p[LIP_UPPER_INNER[5]] + self.p[LIP_LOWER_INNER[5]])
    }

    fn corner_half_width(&self) -> f64 {
        0.5 * (self.p[MOUTH_CORNER_L].x - self.p[MOUTH_CORNER_R].x)
    }

    /// Whether `q` lies on the lips (inside the outer lip contour, seen from the front).
    pub fn on_lips(&self, q: &Vector3<f64>) -> bool {
        let poly = &self.lip_polygon;
        let mut inside = false;
        let mut j = poly.len() - 1;
        for i in 0..poly.len() {
            let (a, b) = (poly[i], poly[j]);
            if (a.y > q.y) != (b.y > q.y) && q.x < (b.x - a.x) * (q.y - a.y) / (b.y - a.y) + a.x {
                inside = !inside;
            }
            j = i;
        }
        inside
    }

    /// 1 on the lips, falling to 0 `reach` beyond the outer lip contour (front view).
    fn lip_weight(&self, q: &Vector3<f64>, reach: f64) -> f64 {
        if self.on_lips(q) {
            return 1.0;
        }
        let d = self
            .lip_polygon
            .iter()
            .map(|c| ((c.x - q.x).powi(2) + (c.y - q.y).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        falloff(d, reach)
    }

    /// Side mask: 1 on the `side` half of the face (+1 left, -1 right), 0 on the other.
    fn side_mask(q: &Vector3<f64>, side: f64) -> f64 {
        smoothstep(-0.3 * CM, 0.8 * CM, side * q.x)
    }

    fn field(&self, f: impl Fn(&Vector3<f64>) -> Vector3<f64>) -> Vec<Vector3<f64>> {
        self.p.iter().map(f).collect()
    }

    /// Jaw skinning weights: 1 below the lips' parting line, 0 above it. The transition is 3 mm
    /// wide between the lips, widens to 15 mm at the mouth corners (which get 0.5, so the
    /// corners stretch instead of folding) and to 30 mm towards the ears, where the line rises to
    /// the jaw joint.
    pub fn jaw_weights(&self) -> Vec<f64> {
        let xi = self.p[LIP_UPPER_INNER[10]].x;
        let xo = self.p[MOUTH_CORNER_L].x;
        let (yi, _) = self.lip_line(xi);
        let yo = self.p[MOUTH_CORNER_L].y;
        let ear_x = 7.3 * CM;
        let ear_y = -1.5 * CM;
        self.p
            .iter()
            .map(|q| {
                let ax = q.x.abs();
                let line = if ax <= xi {
                    self.lip_line(q.x).0
                } else if ax <= xo {
                    yi + (yo - yi) * (ax - xi) / (xo - xi)
                } else {
                    let t = ((ax - xo) / (ear_x - xo)).min(1.0);
                    yo + (ear_y - yo) * t.powf(1.5)
                };
                let band = if ax <= xo {
                    0.3 * CM + 1.2 * CM * smoothstep(0.4 * xi, xo, ax)
                } else {
                    1.5 * CM + 1.5 * CM * ((ax - xo) / (ear_x - xo)).min(1.0)
                };
                smoothstep(0.0, 1.0, (line - q.y) / band + 0.5)
            })
            .collect()
    }

    /// Mouth corner pulled up, out and back, with the cheek raised.
    pub fn smile(&self, side: f64) -> Vec<Vector3<f64>> {
        let corner = self.p[if side > 0.0 {
            MOUTH_CORNER_L
        } else {
            MOUTH_CORNER_R
        }];
        let cheek = corner + Vector3::new(side * 1.2 * CM, 2.3 * CM, -0.3 * CM);
        self.field(|q| {
            let m = Self::side_mask(q, side);
            let g = falloff((q - corner).norm(), 2.6 * CM) * m;
            let c = falloff((q - cheek).norm(), 2.4 * CM) * m;
            Vector3::new(side * 0.45 * CM, 0.55 * CM, -0.25 * CM) * g
                + Vector3::new(0.0, 0.3 * CM, 0.1 * CM) * c
        })
    }

    /// Mouth corner pulled down and slightly out.
    pub fn frown(&self, side: f64) -> Vec<Vector3<f64>> {
        let corner = self.p[if side > 0.0 {
            MOUTH_CORNER_L
        } else {
            MOUTH_CORNER_R
        }];
        let below = corner + Vector3::new(0.2 * side * CM, -1.2 * CM, 0.0);
        self.field(|q| {
            let m = Self::side_mask(q, side);
            let g = falloff((q - corner).norm(), 2.2 * CM) * m;
            let h = falloff((q - below).norm(), 1.8 * CM) * m;
            Vector3::new(side * 0.15 * CM, -0.55 * CM, 0.0) * g
                + Vector3::new(0.0, -0.15 * CM, 0.05 * CM) * h
        })
    }

    /// Mouth corner pulled straight out, lips flattened against the teeth.
    pub fn stretch(&self, side: f64) -> Vec<Vector3<f64>> {
        let corner = self.p[if side > 0.0 {
            MOUTH_CORNER_L
        } else {
            MOUTH_CORNER_R
        }];
        self.field(|q| {
            let m = Self::side_mask(q, side);
            let g = falloff((q - corner).norm(), 2.8 * CM) * m;
            Vector3::new(side * 0.6 * CM, -0.15 * CM, -0.2 * CM) * g
        })
    }

    /// Lips gathered towards the centre and pushed forward.
    pub fn pucker(&self) -> Vec<Vector3<f64>> {
        let c = self.mouth_centre();
        let hw = self.corner_half_width();
        self.field(|q| {
            let g = self.lip_weight(q, 1.2 * CM);
            let across = (1.0 - ((q.x - c.x) / (1.6 * hw)).powi(2)).max(0.0);
            Vector3::new(-0.35 * (q.x - c.x), -0.1 * (q.y - c.y), 0.55 * CM * across) * g
        })
    }

    /// Lips pushed forward and parted into an O.
    pub fn funnel(&self) -> Vec<Vector3<f64>> {
        let c = self.mouth_centre();
        let hw = self.corner_half_width();
        self.field(|q| {
            let g = self.lip_weight(q, 1.0 * CM);
            let (line, _) = self.lip_line(q.x);
            let across = (1.0 - ((q.x - c.x) / hw).powi(2)).max(0.0);
            let open = if q.y >= line { 0.3 * CM } else { -0.35 * CM } * across;
            Vector3::new(-0.25 * (q.x - c.x), open, 0.4 * CM * across) * g
        })
    }

    /// Upper lip raised between the corners, fading to the base of the nose.
    pub fn upper_lip_up(&self) -> Vec<Vector3<f64>> {
        let hw = self.corner_half_width();
        let nose = self.p[SUBNASALE].y;
        self.field(|q| {
            let (line, _) = self.lip_line(q.x);
            if q.y < line {
                return Vector3::zeros();
            }
            let across = (1.0 - (q.x / (1.15 * hw)).powi(2)).max(0.0);
            let up = 1.0 - smoothstep(line, nose, q.y);
            Vector3::new(0.0, 0.35 * CM, 0.1 * CM) * (across * up)
        })
    }

    /// Lower lip pulled down between the corners, fading towards the chin.
    pub fn lower_lip_down(&self) -> Vec<Vector3<f64>> {
        let hw = self.corner_half_width();
        self.field(|q| {
            let (line, _) = self.lip_line(q.x);
            if q.y >= line {
                return Vector3::zeros();
            }
            let across = (1.0 - (q.x / (1.15 * hw)).powi(2)).max(0.0);
            let down = 1.0 - smoothstep(0.0, 1.8 * CM, line - q.y);
            Vector3::new(0.0, -0.35 * CM, 0.1 * CM) * (across * down)
        })
    }

    /// Lips pressed together: the inner contours meet at the parting line, lips thin and roll in.
    pub fn lips_press(&self) -> Vec<Vector3<f64>> {
        self.field(|q| {
            let (line, half_gap) = self.lip_line(q.x);
            let g = self.lip_weight(q, 0.6 * CM);
            let d = (q.y - line).abs();
            // The contours stop PRESS_GAP apart: pressed exactly onto one line, the lips'
            // surfaces near the corners cross each other and the mouth interior.
            let reach = (half_gap - 0.5 * PRESS_GAP).max(0.0);
            let close = reach * (1.0 - smoothstep(half_gap, half_gap + 1.0 * CM, d));
            let dy = if q.y >= line { -close } else { close };
            Vector3::new(0.0, dy, -0.12 * CM) * g
        })
    }

    fn brow_weight(&self, q: &Vector3<f64>, brow: &[usize], reach: f64) -> f64 {
        let d = brow
            .iter()
            .map(|&i| (self.p[i] - q).norm())
            .fold(f64::INFINITY, f64::min);
        falloff(d, reach)
    }

    /// Both brows raised, the forehead following.
    pub fn brow_up(&self) -> Vec<Vector3<f64>> {
        let eye_top = self.p[EYE_L_UPPER[4]].y;
        self.field(|q| {
            let g =
                self.brow_weight(q, &BROW_L, 2.2 * CM)
                    .max(self.brow_weight(q, &BROW_R, 2.2 * CM));
            let above_eye = smoothstep(eye_top, eye_top + 0.9 * CM, q.y);
            Vector3::new(0.0, 0.6 * CM, 0.05 * CM) * (g * above_eye)
        })
    }

    /// One brow lowered and drawn towards the nose.
    pub fn brow_down(&self, side: f64) -> Vec<Vector3<f64>> {
        let brow: &[usize] = if side > 0.0 { &BROW_L } else { &BROW_R };
        let eye_top = self.p[EYE_L_UPPER[4]].y;
        self.field(|q| {
            let g = self.brow_weight(q, brow, 1.8 * CM) * Self::side_mask(q, side);
            let above_eye = smoothstep(eye_top, eye_top + 0.9 * CM, q.y);
            Vector3::new(-side * 0.2 * CM, -0.4 * CM, 0.0) * (g * above_eye)
        })
    }

    /// The upper lid closes onto the lower lid (which rises a quarter of the way in the middle).
    pub fn blink(&self, side: f64) -> Vec<Vector3<f64>> {
        let (up, lo): (&[usize], &[usize]) = if side > 0.0 {
            (&EYE_L_UPPER, &EYE_L_LOWER)
        } else {
            (&EYE_R_UPPER, &EYE_R_LOWER)
        };
        let up = contour(self.p, up);
        let lo = contour(self.p, lo);
        let (x0, x1) = (up[0].x, up[up.len() - 1].x);
        self.field(|q| {
            if q.x < x0 - 0.2 * CM || q.x > x1 + 0.2 * CM {
                return Vector3::zeros();
            }
            let u = at_x(&up, q.x);
            let l = at_x(&lo, q.x);
            // The lids meet a quarter of the way up in the middle, half way at the corners, so
            // the lid line stays between the corners and nothing folds there.
            let middle = (std::f64::consts::PI * ((q.x - x0) / (x1 - x0)).clamp(0.0, 1.0)).sin();
            let meet = l + (u - l) * (0.5 - 0.25 * middle);
            // The lids stop LID_GAP apart (less at the corners, where they already meet): lids
            // meeting exactly cross each other in 3-D where the eye's surface curves.
            let gap = (u.y - l.y).min(LID_GAP) * 0.5;
            let (meet_u, meet_l) = (meet + Vector3::y() * gap, meet - Vector3::y() * gap);
            if q.y >= u.y - 1e-9 {
                (meet_u - u) * falloff(q.y - u.y, 0.9 * CM)
            } else if q.y <= l.y + 1e-9 {
                (meet_l - l) * falloff(l.y - q.y, 0.5 * CM)
            } else {
                // Between the lids no canonical vertex lies; this keeps the field continuous.
                let t = (q.y - l.y) / (u.y - l.y);
                (meet_l - l) * (1.0 - t) + (meet_u - u) * t
            }
        })
    }

    /// Both cheeks pushed out, as when blowing air into the mouth.
    pub fn cheek_puff(&self) -> Vec<Vector3<f64>> {
        let c = self.mouth_centre();
        let cheeks = [
            c + Vector3::new(3.3 * CM, 0.8 * CM, -1.2 * CM),
            c + Vector3::new(-3.3 * CM, 0.8 * CM, -1.2 * CM),
        ];
        self.field(|q| {
            cheeks
                .iter()
                .map(|k| {
                    let g = falloff((q - k).norm(), 2.8 * CM);
                    Vector3::new(k.x.signum() * 0.35 * CM, 0.0, 0.2 * CM) * g
                })
                .sum()
        })
    }

    /// Every demo shape, dense over the face vertices, in [`DEMO_SHAPES`] order.
    pub fn all_shapes(&self) -> Vec<(&'static str, Vec<Vector3<f64>>)> {
        let fields = vec![
            self.smile(1.0),
            self.smile(-1.0),
            self.frown(1.0),
            self.frown(-1.0),
            self.stretch(1.0),
            self.stretch(-1.0),
            self.pucker(),
            self.funnel(),
            self.upper_lip_up(),
            self.lower_lip_down(),
            self.lips_press(),
            self.brow_up(),
            self.brow_down(1.0),
            self.brow_down(-1.0),
            self.blink(1.0),
            self.blink(-1.0),
            self.cheek_puff(),
        ];
        DEMO_SHAPES.iter().copied().zip(fields).collect()
    }
}
