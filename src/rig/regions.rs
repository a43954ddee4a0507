//! Semantic regions of the MediaPipe canonical face mesh, as FaceMesh landmark indices (vertex i
//! is landmark i). Contours run from the subject's right (-x) to the subject's left (+x).
//! "Left" and "right" are the subject's (ARKit's naming).

/// Outer upper lip, corner 61 to corner 291.
pub const LIP_UPPER_OUTER: [usize; 11] = [61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291];
/// Outer lower lip, corner 61 to corner 291.
pub const LIP_LOWER_OUTER: [usize; 11] = [61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291];
/// Inner upper lip, corner 78 to corner 308.
pub const LIP_UPPER_INNER: [usize; 11] = [78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308];
/// Inner lower lip, corner 78 to corner 308.
pub const LIP_LOWER_INNER: [usize; 11] = [78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308];

/// Outer mouth corners: the subject's right and left.
pub const MOUTH_CORNER_R: usize = 61;
pub const MOUTH_CORNER_L: usize = 291;

/// Eyelid contours, outer to inner corner for the right eye and inner to outer for the left
/// (both in increasing x).
pub const EYE_R_UPPER: [usize; 9] = [33, 246, 161, 160, 159, 158, 157, 173, 133];
pub const EYE_R_LOWER: [usize; 9] = [33, 7, 163, 144, 145, 153, 154, 155, 133];
pub const EYE_L_UPPER: [usize; 9] = [362, 398, 384, 385, 386, 387, 388, 466, 263];
pub const EYE_L_LOWER: [usize; 9] = [362, 382, 381, 380, 374, 373, 390, 249, 263];

/// Eyebrows: upper and lower edges.
pub const BROW_R: [usize; 10] = [70, 63, 105, 66, 107, 46, 53, 52, 65, 55];
pub const BROW_L: [usize; 10] = [300, 293, 334, 296, 336, 276, 283, 282, 295, 285];

/// Subnasale (base of the nose above the upper lip) and the chin's lowest point.
pub const SUBNASALE: usize = 2;
pub const CHIN: usize = 152;
