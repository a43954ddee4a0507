//! The face crop and its resampling as explicit linear operators.
//!
//! A [`FaceCrop`] is a square, optionally rolled, region of the plate. Resampling it to the
//! network's input size is one linear map of the plate image: each output pixel is a bilinear
//! blend of (at most) 4 plate pixels. [`Resampler`] holds that map as sparse taps, applies it and
//! its transpose (for vector-Jacobian products), and exports it as the Jacobian of the resampled
//! image with respect to the plate image. The crop itself is held fixed while a Jacobian is taken
//! (dD/dF = 0, as in Bao et al.). Frames and the pixel-centre convention: docs/conventions.md,
//! section "Crops and landmarks".

use thiserror::Error;

use super::detector::{Detection, keypoint};

#[derive(Debug, Error)]
pub enum CropError {
    #[error("image buffer holds {got} values, expected {width}x{height}x{channels} = {expected}")]
    BadBuffer {
        width: usize,
        height: usize,
        channels: usize,
        got: usize,
        expected: usize,
    },
    #[error(
        "{what}: image is {got_w}x{got_h}x{got_c}, operator expects {want_w}x{want_h}x{want_c}"
    )]
    ShapeMismatch {
        what: &'static str,
        got_w: usize,
        got_h: usize,
        got_c: usize,
        want_w: usize,
        want_h: usize,
        want_c: usize,
    },
    #[error("crop size must be positive and finite, got {0}")]
    BadSize(f64),
}

/// A float image, row-major with interleaved channels (HWC), values in whatever range the
/// caller uses (0..255 for plates read from 8-bit files).
#[derive(Clone, Debug, PartialEq)]
pub struct FloatImage {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<f32>,
}

impl FloatImage {
    pub fn new(
        width: usize,
        height: usize,
        channels: usize,
        data: Vec<f32>,
    ) -> Result<Self, CropError> {
        let expected = width * height * channels;
        if data.len() != expected {
            return Err(CropError::BadBuffer {
                width,
                height,
                channels,
                got: data.len(),
                expected,
            });
        }
        Ok(FloatImage {
            width,
            height,
            channels,
            data,
        })
    }

    pub fn zeros(width: usize, height: usize, channels: usize) -> Self {
        FloatImage {
            width,
            height,
            channels,
            data: vec![0.0; width * height * channels],
        }
    }

    /// An 8-bit RGB image as floats 0..255.
    pub fn from_rgb8(img: &image::RgbImage) -> Self {
        FloatImage {
            width: img.width() as usize,
            height: img.height() as usize,
            channels: 3,
            data: img.as_raw().iter().map(|&v| v as f32).collect(),
        }
    }

    /// Back to 8-bit RGB, clamping to 0..255 (3-channel images only; others are replicated/cut).
    pub fn to_rgb8(&self) -> image::RgbImage {
        let mut out = image::RgbImage::new(self.width as u32, self.height as u32);
        for (i, px) in out.pixels_mut().enumerate() {
            for c in 0..3 {
                let v = self.data[i * self.channels + c.min(self.channels - 1)];
                px.0[c] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
        out
    }

    pub fn get(&self, x: usize, y: usize, c: usize) -> f32 {
        self.data[(y * self.width + x) * self.channels + c]
    }
}

/// A 2-D similarity `q = scale * R(angle) * p + translation`, `R` rotating the +x axis toward +y
/// (clockwise on screen, since y points down).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity2 {
    pub scale: f64,
    pub angle: f64,
    pub translation: [f64; 2],
}

impl Similarity2 {
    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let j = self.jacobian();
        [
            j[0][0] * p[0] + j[0][1] * p[1] + self.translation[0],
            j[1][0] * p[0] + j[1][1] * p[1] + self.translation[1],
        ]
    }

    /// dq/dp, row-major.
    pub fn jacobian(&self) -> [[f64; 2]; 2] {
        let (s, c) = self.angle.sin_cos();
        [
            [self.scale * c, -self.scale * s],
            [self.scale * s, self.scale * c],
        ]
    }

    pub fn inverse(&self) -> Similarity2 {
        let inv = Similarity2 {
            scale: 1.0 / self.scale,
            angle: -self.angle,
            translation: [0.0, 0.0],
        };
        let t = inv.apply(self.translation);
        Similarity2 {
            translation: [-t[0], -t[1]],
            ..inv
        }
    }
}

/// How samples outside the plate are filled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Border {
    /// Zero outside (MediaPipe's letterbox for the detector).
    Zero,
    /// The nearest edge pixel (MediaPipe's default for the landmark crop).
    Replicate,
}

/// A square crop of the plate: centre and side in plate pixels, roll in radians (positive turns
/// the crop's x axis from the plate's +x toward +y).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FaceCrop {
    pub centre: [f64; 2],
    pub size: f64,
    pub roll: f64,
}

/// How a detection becomes a landmark crop.
#[derive(Clone, Copy, Debug)]
pub struct CropOptions {
    /// Side of the square crop relative to the longer side of the detection box (MediaPipe: 1.5).
    pub margin: f64,
    /// Roll the crop so the eye keypoints lie on its horizontal (MediaPipe: yes).
    pub roll_from_eyes: bool,
}

impl Default for CropOptions {
    fn default() -> Self {
        CropOptions {
            margin: 1.5,
            roll_from_eyes: true,
        }
    }
}

impl FaceCrop {
    /// The square region covering a `width` x `height` plate, centred (the detector's letterbox).
    pub fn letterbox(width: usize, height: usize) -> FaceCrop {
        FaceCrop {
            centre: [(width as f64 - 1.0) * 0.5, (height as f64 - 1.0) * 0.5],
            size: width.max(height) as f64,
            roll: 0.0,
        }
    }

    /// The landmark crop of a detection in plate pixels: centred on the box, side `margin` times
    /// the box's longer side, rolled so that the left eye (keypoint 1) lies on the crop's +x axis
    /// from the right eye (keypoint 0).
    pub fn from_detection(det: &Detection, opts: &CropOptions) -> FaceCrop {
        let c = det.bbox.centre();
        let long = det.bbox.width().max(det.bbox.height()) as f64;
        let roll = if opts.roll_from_eyes {
            let a = det.keypoints[keypoint::RIGHT_EYE];
            let b = det.keypoints[keypoint::LEFT_EYE];
            ((b[1] - a[1]) as f64).atan2((b[0] - a[0]) as f64)
        } else {
            0.0
        };
        FaceCrop {
            centre: [c[0] as f64, c[1] as f64],
            size: long * opts.margin,
            roll,
        }
    }

    /// The similarity taking crop pixel coordinates of an `out_size` x `out_size` crop (pixel
    /// centres at integers) to plate pixel coordinates.
    pub fn crop_to_plate(&self, out_size: usize) -> Similarity2 {
        let scale = self.size / out_size as f64;
        let half = (out_size as f64 - 1.0) * 0.5;
        let rot = Similarity2 {
            scale,
            angle: self.roll,
            translation: [0.0, 0.0],
        };
        let t = rot.apply([half, half]);
        Similarity2 {
            translation: [self.centre[0] - t[0], self.centre[1] - t[1]],
            ..rot
        }
    }

    /// Maps a landmark from crop pixels back to plate pixels, with its 2x2 Jacobian d(plate)/d(crop).
    pub fn uncrop(&self, out_size: usize, p: [f64; 2]) -> ([f64; 2], [[f64; 2]; 2]) {
        let s = self.crop_to_plate(out_size);
        (s.apply(p), s.jacobian())
    }

    /// The bilinear resampling operator producing the `out_size` x `out_size` crop from a
    /// `width` x `height` x `channels` plate.
    pub fn resampler(
        &self,
        width: usize,
        height: usize,
        channels: usize,
        out_size: usize,
        border: Border,
    ) -> Result<Resampler, CropError> {
        if !(self.size.is_finite() && self.size > 0.0) {
            return Err(CropError::BadSize(self.size));
        }
        Ok(Resampler::affine(
            &self.crop_to_plate(out_size),
            [width, height, channels],
            [out_size, out_size],
            border,
        ))
    }
}

/// A bilinear resampling `out = S in` of an image under an affine map from output pixels to input
/// pixels. The same taps act on every channel.
#[derive(Clone, Debug)]
pub struct Resampler {
    pub in_width: usize,
    pub in_height: usize,
    pub channels: usize,
    pub out_width: usize,
    pub out_height: usize,
    /// Per output pixel, 4 (input pixel index, weight) taps; weight 0 for taps outside.
    taps: Vec<[(u32, f32); 4]>,
}

/// The Jacobian of a resampled image with respect to its input image, in compressed-row form over
/// flattened HWC buffers: row `(y*W_out + x)*C + c`, column `(y*W_in + x)*C + c`.
#[derive(Clone, Debug)]
pub struct SparseJacobian {
    pub rows: usize,
    pub cols: usize,
    pub row_ptr: Vec<usize>,
    pub col_idx: Vec<usize>,
    pub values: Vec<f64>,
}

impl SparseJacobian {
    pub fn matvec(&self, x: &[f64]) -> Vec<f64> {
        (0..self.rows)
            .map(|r| {
                (self.row_ptr[r]..self.row_ptr[r + 1])
                    .map(|k| self.values[k] * x[self.col_idx[k]])
                    .sum()
            })
            .collect()
    }
}

impl Resampler {
    /// `map` takes output pixel coordinates to input pixel coordinates (pixel centres at integers).
    pub fn affine(
        map: &Similarity2,
        input: [usize; 3],
        output: [usize; 2],
        border: Border,
    ) -> Resampler {
        let [iw, ih, ch] = input;
        let [ow, oh] = output;
        let mut taps = Vec::with_capacity(ow * oh);
        for y in 0..oh {
            for x in 0..ow {
                let p = map.apply([x as f64, y as f64]);
                taps.push(bilinear_taps(p, iw, ih, border));
            }
        }
        Resampler {
            in_width: iw,
            in_height: ih,
            channels: ch,
            out_width: ow,
            out_height: oh,
            taps,
        }
    }

    fn check(
        &self,
        img: &FloatImage,
        what: &'static str,
        w: usize,
        h: usize,
    ) -> Result<(), CropError> {
        if img.width != w || img.height != h || img.channels != self.channels {
            return Err(CropError::ShapeMismatch {
                what,
                got_w: img.width,
                got_h: img.height,
                got_c: img.channels,
                want_w: w,
                want_h: h,
                want_c: self.channels,
            });
        }
        Ok(())
    }

    /// `S x`: the resampled image.
    pub fn apply(&self, input: &FloatImage) -> Result<FloatImage, CropError> {
        self.check(input, "resample input", self.in_width, self.in_height)?;
        let c = self.channels;
        let mut out = FloatImage::zeros(self.out_width, self.out_height, c);
        for (o, taps) in self.taps.iter().enumerate() {
            let dst = &mut out.data[o * c..(o + 1) * c];
            for &(i, w) in taps {
                if w != 0.0 {
                    let src = &input.data[i as usize * c..(i as usize + 1) * c];
                    for k in 0..c {
                        dst[k] += w * src[k];
                    }
                }
            }
        }
        Ok(out)
    }

    /// `S^T y`: spreads an output-sized image (e.g. a gradient) back onto the input grid.
    pub fn apply_transpose(&self, output: &FloatImage) -> Result<FloatImage, CropError> {
        self.check(output, "transpose input", self.out_width, self.out_height)?;
        let c = self.channels;
        let mut inp = FloatImage::zeros(self.in_width, self.in_height, c);
        for (o, taps) in self.taps.iter().enumerate() {
            let src = &output.data[o * c..(o + 1) * c];
            for &(i, w) in taps {
                if w != 0.0 {
                    let dst = &mut inp.data[i as usize * c..(i as usize + 1) * c];
                    for k in 0..c {
                        dst[k] += w * src[k];
                    }
                }
            }
        }
        Ok(inp)
    }

    /// d(S x)/dx. Bilinear resampling is linear in the image, so this is `S` itself.
    pub fn jacobian(&self) -> SparseJacobian {
        let c = self.channels;
        let mut row_ptr = vec![0];
        let mut col_idx = Vec::new();
        let mut values = Vec::new();
        for taps in &self.taps {
            // Replicated borders can repeat an input pixel: merge duplicate columns.
            let mut merged: Vec<(u32, f32)> = Vec::with_capacity(4);
            for &(i, w) in taps {
                if w == 0.0 {
                    continue;
                }
                match merged.iter_mut().find(|m| m.0 == i) {
                    Some(m) => m.1 += w,
                    None => merged.push((i, w)),
                }
            }
            merged.sort_by_key(|m| m.0);
            for k in 0..c {
                for &(i, w) in &merged {
                    col_idx.push(i as usize * c + k);
                    values.push(w as f64);
                }
                row_ptr.push(col_idx.len());
            }
        }
        SparseJacobian {
            rows: self.out_width * self.out_height * c,
            cols: self.in_width * self.in_height * c,
            row_ptr,
            col_idx,
            values,
        }
    }
}

fn bilinear_taps(p: [f64; 2], w: usize, h: usize, border: Border) -> [(u32, f32); 4] {
    let x0 = p[0].floor();
    let y0 = p[1].floor();
    let fx = p[0] - x0;
    let fy = p[1] - y0;
    let mut out = [(0u32, 0.0f32); 4];
    let corners = [
        (x0, y0, (1.0 - fx) * (1.0 - fy)),
        (x0 + 1.0, y0, fx * (1.0 - fy)),
        (x0, y0 + 1.0, (1.0 - fx) * fy),
        (x0 + 1.0, y0 + 1.0, fx * fy),
    ];
    for (slot, &(x, y, wt)) in out.iter_mut().zip(&corners) {
        let inside = x >= 0.0 && y >= 0.0 && x < w as f64 && y < h as f64;
        let (xi, yi) = match (inside, border) {
            (true, _) => (x as usize, y as usize),
            (false, Border::Zero) => continue,
            (false, Border::Replicate) => (
                x.clamp(0.0, (w - 1) as f64) as usize,
                y.clamp(0.0, (h - 1) as f64) as usize,
            ),
        };
        *slot = ((yi * w + xi) as u32, wt as f32);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::networks::detector::BoundingBox;

    fn pseudo_random(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 33) as f32 / (1u64 << 31) as f32) - 0.5
            })
            .collect()
    }

    fn rolled_crop() -> FaceCrop {
        FaceCrop {
            centre: [30.3, 21.7],
            size: 37.0,
            roll: 0.3,
        }
    }

    #[test]
    fn adjoint_identity_holds() {
        for border in [Border::Zero, Border::Replicate] {
            let s = rolled_crop().resampler(41, 33, 3, 16, border).unwrap();
            let x = FloatImage::new(41, 33, 3, pseudo_random(41 * 33 * 3, 1)).unwrap();
            let y = FloatImage::new(16, 16, 3, pseudo_random(16 * 16 * 3, 2)).unwrap();
            let sx = s.apply(&x).unwrap();
            let sty = s.apply_transpose(&y).unwrap();
            let dot = |a: &[f32], b: &[f32]| -> f64 {
                a.iter().zip(b).map(|(&p, &q)| p as f64 * q as f64).sum()
            };
            let lhs = dot(&sx.data, &y.data);
            let rhs = dot(&x.data, &sty.data);
            assert!(
                (lhs - rhs).abs() < 1e-5 * lhs.abs().max(1.0),
                "{border:?}: {lhs} vs {rhs}"
            );
        }
    }

    #[test]
    fn jacobian_matches_operator_and_finite_differences() {
        let s = rolled_crop()
            .resampler(41, 33, 2, 12, Border::Replicate)
            .unwrap();
        let j = s.jacobian();
        assert_eq!((j.rows, j.cols), (12 * 12 * 2, 41 * 33 * 2));
        let x = pseudo_random(41 * 33 * 2, 3);
        let img = FloatImage::new(41, 33, 2, x.clone()).unwrap();
        let sx = s.apply(&img).unwrap();
        let jx = j.matvec(&x.iter().map(|&v| v as f64).collect::<Vec<_>>());
        for (a, b) in sx.data.iter().zip(&jx) {
            assert!((*a as f64 - b).abs() < 1e-5);
        }
        // finite differences along a random direction (linear map: exact up to rounding)
        let d = pseudo_random(x.len(), 4);
        let h = 0.5f32;
        let plus: Vec<f32> = x.iter().zip(&d).map(|(a, b)| a + h * b).collect();
        let minus: Vec<f32> = x.iter().zip(&d).map(|(a, b)| a - h * b).collect();
        let sp = s.apply(&FloatImage::new(41, 33, 2, plus).unwrap()).unwrap();
        let sm = s
            .apply(&FloatImage::new(41, 33, 2, minus).unwrap())
            .unwrap();
        let jd = j.matvec(&d.iter().map(|&v| v as f64).collect::<Vec<_>>());
        for (k, &jdk) in jd.iter().enumerate() {
            let fd = (sp.data[k] - sm.data[k]) as f64 / (2.0 * h as f64);
            assert!((fd - jdk).abs() < 1e-5, "{k}: {fd} vs {jdk}");
        }
        // at most 4 input pixels per output value
        for r in 0..j.rows {
            assert!(j.row_ptr[r + 1] - j.row_ptr[r] <= 4);
        }
    }

    #[test]
    fn unrolled_unit_scale_crop_is_a_shift() {
        // A 10 px crop of a 10 px image at the image centre reproduces the image.
        let crop = FaceCrop::letterbox(10, 10);
        let img = FloatImage::new(10, 10, 1, pseudo_random(100, 5)).unwrap();
        let out = crop
            .resampler(10, 10, 1, 10, Border::Zero)
            .unwrap()
            .apply(&img)
            .unwrap();
        for (a, b) in out.data.iter().zip(&img.data) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn resampling_reproduces_linear_ramps_inside() {
        // Bilinear sampling is exact on an affine image: the crop of I(x,y)=2x+3y at crop pixel
        // q equals I(crop_to_plate(q)).
        let (w, h) = (60, 50);
        let data = (0..w * h)
            .map(|i| (2 * (i % w) + 3 * (i / w)) as f32)
            .collect();
        let img = FloatImage::new(w, h, 1, data).unwrap();
        let crop = rolled_crop();
        assert!(
            crop.centre[1] - crop.size * 0.71 < 0.0,
            "the test crop should leave the image"
        );
        let out = crop
            .resampler(w, h, 1, 20, Border::Zero)
            .unwrap()
            .apply(&img)
            .unwrap();
        let m = crop.crop_to_plate(20);
        for y in 0..20 {
            for x in 0..20 {
                let p = m.apply([x as f64, y as f64]);
                if p[0] < 0.0 || p[1] < 0.0 || p[0] > (w - 1) as f64 || p[1] > (h - 1) as f64 {
                    continue;
                }
                let want = 2.0 * p[0] + 3.0 * p[1];
                assert!((out.get(x, y, 0) as f64 - want).abs() < 1e-3);
            }
        }
    }

    #[test]
    fn uncrop_inverts_crop_and_jacobian_matches_differences() {
        let crop = rolled_crop();
        let m = crop.crop_to_plate(192);
        // crop centre maps to the crop centre in the plate; crop corners are size/2 * sqrt2 away
        let c = m.apply([95.5, 95.5]);
        assert!((c[0] - 30.3).abs() < 1e-9 && (c[1] - 21.7).abs() < 1e-9);
        let e = m.apply([-0.5, 95.5]); // left edge, middle: along -x of the rolled frame
        assert!((e[0] - (30.3 - 18.5 * 0.3f64.cos())).abs() < 1e-9);
        assert!((e[1] - (21.7 - 18.5 * 0.3f64.sin())).abs() < 1e-9);
        let inv = m.inverse();
        let p = [12.0, 150.0];
        let q = inv.apply(m.apply(p));
        assert!((q[0] - p[0]).abs() < 1e-9 && (q[1] - p[1]).abs() < 1e-9);
        let (_, j) = crop.uncrop(192, p);
        let h = 1e-4;
        for k in 0..2 {
            let mut a = p;
            let mut b = p;
            a[k] += h;
            b[k] -= h;
            let (pa, _) = crop.uncrop(192, a);
            let (pb, _) = crop.uncrop(192, b);
            for r in 0..2 {
                assert!(((pa[r] - pb[r]) / (2.0 * h) - j[r][k]).abs() < 1e-8);
            }
        }
    }

    #[test]
    fn crop_from_detection_squares_box_and_rolls_to_eyes() {
        let mut kp = [[0.0f32; 2]; 6];
        kp[keypoint::RIGHT_EYE] = [40.0, 50.0];
        kp[keypoint::LEFT_EYE] = [60.0, 60.0]; // left eye lower: positive roll
        let det = Detection {
            score: 0.9,
            bbox: BoundingBox {
                x0: 20.0,
                y0: 30.0,
                x1: 80.0,
                y1: 70.0,
            },
            keypoints: kp,
        };
        let crop = FaceCrop::from_detection(&det, &CropOptions::default());
        assert_eq!(crop.centre, [50.0, 50.0]);
        assert!((crop.size - 90.0).abs() < 1e-9);
        assert!((crop.roll - 0.5f64.atan()).abs() < 1e-9);
        // the eyes lie on one crop row
        let inv = crop.crop_to_plate(192).inverse();
        let a = inv.apply([40.0, 50.0]);
        let b = inv.apply([60.0, 60.0]);
        assert!((a[1] - b[1]).abs() < 1e-9 && b[0] > a[0]);
        let flat = FaceCrop::from_detection(
            &det,
            &CropOptions {
                margin: 1.0,
                roll_from_eyes: false,
            },
        );
        assert_eq!((flat.size, flat.roll), (60.0, 0.0));
    }

    #[test]
    fn shape_errors_are_reported() {
        let s = rolled_crop()
            .resampler(41, 33, 3, 16, Border::Zero)
            .unwrap();
        let e = s.apply(&FloatImage::zeros(40, 33, 3)).unwrap_err();
        assert!(e.to_string().contains("40x33x3"), "{e}");
        assert!(FloatImage::new(2, 2, 3, vec![0.0; 5]).is_err());
        let bad = FaceCrop {
            size: 0.0,
            ..rolled_crop()
        };
        assert!(bad.resampler(4, 4, 1, 4, Border::Zero).is_err());
    }
}
