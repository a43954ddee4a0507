//! The rig's parameters: rigid head pose, 6-DOF jaw and blendshape weights, with the flat
//! parameter-vector layout of docs/conventions.md, section "Rig".

use nalgebra::{Matrix3, Vector3};

use super::RigError;
use super::rotation::EulerXyz;

/// Rigid head pose: `x_ref = R(rotation) x_rig + translation` (metres, radians).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose {
    pub rotation: EulerXyz,
    pub translation: Vector3<f64>,
}

impl Pose {
    /// The rig's front (+z, y up) facing a camera of docs/conventions.md's camera frame (x right,
    /// y down, z forward) whose frame is the reference frame, `distance` metres in front of it.
    pub fn facing_camera(distance: f64) -> Self {
        Self {
            rotation: EulerXyz::new(std::f64::consts::PI, 0.0, 0.0),
            translation: Vector3::new(0.0, 0.0, distance),
        }
    }

    pub fn matrix(&self) -> Matrix3<f64> {
        self.rotation.matrix()
    }

    pub fn apply(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.matrix() * x + self.translation
    }
}

/// Jaw joint motion in the rig frame, about the rig's jaw pivot:
/// `x_jaw = R(rotation) (x - pivot) + pivot + translation`. Positive `rotation.x` opens the mouth.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JawPose {
    pub rotation: EulerXyz,
    pub translation: Vector3<f64>,
}

/// Blendshape weights, in the rig's blendshape order (`Rig::blendshape_names`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Weights(pub Vec<f64>);

impl Weights {
    pub fn zeros(n: usize) -> Self {
        Self(vec![0.0; n])
    }
    pub fn len(&self) -> usize {
        self.0.len()
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// Every parameter of a rig.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RigParams {
    pub pose: Pose,
    pub jaw: JawPose,
    pub weights: Weights,
}

/// One scalar parameter. Its position in the flat vector is `index()`; its name is `name()`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ParamId {
    /// Head rotation about x, y, z (0, 1, 2): "rot_x", "rot_y", "rot_z".
    Rotation(usize),
    /// Head translation: "tx", "ty", "tz".
    Translation(usize),
    /// Jaw rotation about the pivot: "jaw_rx", "jaw_ry", "jaw_rz".
    JawRotation(usize),
    /// Jaw translation: "jaw_tx", "jaw_ty", "jaw_tz".
    JawTranslation(usize),
    /// Blendshape weight k, named by the rig.
    Blendshape(usize),
}

/// Number of pose and jaw parameters that precede the blendshape weights in the flat vector.
pub const NUM_POSE_JAW: usize = 12;

const FIXED_NAMES: [&str; NUM_POSE_JAW] = [
    "rot_x", "rot_y", "rot_z", "tx", "ty", "tz", "jaw_rx", "jaw_ry", "jaw_rz", "jaw_tx", "jaw_ty",
    "jaw_tz",
];

impl ParamId {
    /// Position in the flat vector: `[rot_x rot_y rot_z tx ty tz jaw_rx jaw_ry jaw_rz jaw_tx jaw_ty
    /// jaw_tz w_0 .. w_{K-1}]`.
    pub fn index(&self) -> usize {
        match *self {
            ParamId::Rotation(a) => a,
            ParamId::Translation(a) => 3 + a,
            ParamId::JawRotation(a) => 6 + a,
            ParamId::JawTranslation(a) => 9 + a,
            ParamId::Blendshape(k) => NUM_POSE_JAW + k,
        }
    }

    pub fn from_index(i: usize) -> Self {
        match i {
            0..3 => ParamId::Rotation(i),
            3..6 => ParamId::Translation(i - 3),
            6..9 => ParamId::JawRotation(i - 6),
            9..12 => ParamId::JawTranslation(i - 9),
            _ => ParamId::Blendshape(i - NUM_POSE_JAW),
        }
    }

    pub fn name(&self, blendshape_names: &[String]) -> String {
        match *self {
            ParamId::Blendshape(k) => blendshape_names
                .get(k)
                .cloned()
                .unwrap_or_else(|| format!("blendshape_{k}")),
            other => FIXED_NAMES[other.index()].to_string(),
        }
    }

    /// Parses "rot_x", "tz", "jaw_ry", or a blendshape name.
    pub fn parse(name: &str, blendshape_names: &[String]) -> Result<Self, RigError> {
        if let Some(i) = FIXED_NAMES.iter().position(|n| *n == name) {
            return Ok(Self::from_index(i));
        }
        if let Some(k) = blendshape_names.iter().position(|n| n == name) {
            return Ok(ParamId::Blendshape(k));
        }
        Err(RigError::UnknownParameter {
            name: name.to_string(),
            known: FIXED_NAMES
                .iter()
                .map(|s| s.to_string())
                .chain(blendshape_names.iter().cloned())
                .collect::<Vec<_>>()
                .join(", "),
        })
    }
}

/// The parameters to differentiate with respect to, in the order the tangents come out.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ParamSelection(pub Vec<ParamId>);

impl ParamSelection {
    /// The six rigid parameters.
    pub fn rigid() -> Self {
        Self((0..6).map(ParamId::from_index).collect())
    }
    /// Rigid pose and jaw: 12 parameters.
    pub fn pose_and_jaw() -> Self {
        Self((0..NUM_POSE_JAW).map(ParamId::from_index).collect())
    }
    /// Every parameter of a rig with `num_blendshapes` shapes, in flat-vector order.
    pub fn all(num_blendshapes: usize) -> Self {
        Self(
            (0..NUM_POSE_JAW + num_blendshapes)
                .map(ParamId::from_index)
                .collect(),
        )
    }
    pub fn from_names<S: AsRef<str>>(
        names: &[S],
        blendshape_names: &[String],
    ) -> Result<Self, RigError> {
        names
            .iter()
            .map(|n| ParamId::parse(n.as_ref(), blendshape_names))
            .collect::<Result<Vec<_>, _>>()
            .map(Self)
    }
    pub fn len(&self) -> usize {
        self.0.len()
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

impl RigParams {
    /// Neutral expression, identity pose, for a rig with `num_blendshapes` shapes.
    pub fn neutral(num_blendshapes: usize) -> Self {
        Self {
            pose: Pose::default(),
            jaw: JawPose::default(),
            weights: Weights::zeros(num_blendshapes),
        }
    }

    pub fn get(&self, p: ParamId) -> f64 {
        match p {
            ParamId::Rotation(a) => self.pose.rotation.as_array()[a],
            ParamId::Translation(a) => self.pose.translation[a],
            ParamId::JawRotation(a) => self.jaw.rotation.as_array()[a],
            ParamId::JawTranslation(a) => self.jaw.translation[a],
            ParamId::Blendshape(k) => self.weights.0.get(k).copied().unwrap_or(0.0),
        }
    }

    /// Sets one parameter; a blendshape index past the end grows the weights with zeros.
    pub fn set(&mut self, p: ParamId, value: f64) {
        match p {
            ParamId::Rotation(a) => {
                let mut r = self.pose.rotation.as_array();
                r[a] = value;
                self.pose.rotation = EulerXyz::from_array(r);
            }
            ParamId::Translation(a) => self.pose.translation[a] = value,
            ParamId::JawRotation(a) => {
                let mut r = self.jaw.rotation.as_array();
                r[a] = value;
                self.jaw.rotation = EulerXyz::from_array(r);
            }
            ParamId::JawTranslation(a) => self.jaw.translation[a] = value,
            ParamId::Blendshape(k) => {
                if self.weights.0.len() <= k {
                    self.weights.0.resize(k + 1, 0.0);
                }
                self.weights.0[k] = value;
            }
        }
    }

    /// The flat vector of docs/conventions.md, section "Rig".
    pub fn to_vector(&self) -> Vec<f64> {
        (0..NUM_POSE_JAW + self.weights.len())
            .map(|i| self.get(ParamId::from_index(i)))
            .collect()
    }

    pub fn from_vector(v: &[f64], num_blendshapes: usize) -> Result<Self, RigError> {
        if v.len() != NUM_POSE_JAW + num_blendshapes {
            return Err(RigError::ParameterCount {
                expected: NUM_POSE_JAW + num_blendshapes,
                found: v.len(),
            });
        }
        let mut p = Self::neutral(num_blendshapes);
        for (i, x) in v.iter().enumerate() {
            p.set(ParamId::from_index(i), *x);
        }
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_layout_round_trips() {
        let names = vec!["smile_L".to_string(), "blink_R".to_string()];
        let v: Vec<f64> = (0..14).map(|i| i as f64 * 0.1 - 0.3).collect();
        let p = RigParams::from_vector(&v, 2).unwrap();
        assert_eq!(p.to_vector(), v);
        assert_eq!(p.pose.translation.z, v[5]);
        assert_eq!(p.jaw.rotation.x, v[6]);
        assert_eq!(p.weights.0[1], v[13]);
        for i in 0..14 {
            let id = ParamId::from_index(i);
            assert_eq!(id.index(), i);
            assert_eq!(ParamId::parse(&id.name(&names), &names).unwrap(), id);
        }
        assert!(matches!(
            RigParams::from_vector(&v, 3),
            Err(RigError::ParameterCount {
                expected: 15,
                found: 14
            })
        ));
        let err = ParamId::parse("smile", &names).unwrap_err().to_string();
        assert!(err.contains("smile_L") && err.contains("jaw_rx"), "{err}");
    }

    #[test]
    fn facing_camera_puts_the_face_towards_the_camera() {
        let pose = Pose::facing_camera(0.5);
        // The nose (+z in the rig) points to the camera (-z in the camera frame); up is -y there.
        let nose = pose.apply(&Vector3::new(0.0, 0.0, 0.1));
        let forehead = pose.apply(&Vector3::new(0.0, 0.1, 0.0));
        assert!((nose.z - 0.4).abs() < 1e-12);
        assert!((forehead.y + 0.1).abs() < 1e-12);
    }
}
