//! Flow visualisation with the Middlebury colour wheel of Baker et al., "A Database and
//! Evaluation Methodology for Optical Flow" (IJCV 2011): hue is the flow direction, saturation
//! its magnitude relative to the largest one; flows beyond that radius are darkened.

use std::path::Path;

use super::{FlowError, FlowField};

/// Segment lengths of the wheel: red-yellow, yellow-green, green-cyan, cyan-blue, blue-magenta,
/// magenta-red (55 colours).
const SEGMENTS: [usize; 6] = [15, 6, 4, 11, 13, 6];

/// The 55 wheel colours, channels 0..255.
pub fn colour_wheel() -> Vec<[f64; 3]> {
    let mut wheel = Vec::with_capacity(55);
    let ramp = |i: usize, n: usize| (255.0 * i as f64 / n as f64).floor();
    let [ry, yg, gc, cb, bm, mr] = SEGMENTS;
    wheel.extend((0..ry).map(|i| [255.0, ramp(i, ry), 0.0]));
    wheel.extend((0..yg).map(|i| [255.0 - ramp(i, yg), 255.0, 0.0]));
    wheel.extend((0..gc).map(|i| [0.0, 255.0, ramp(i, gc)]));
    wheel.extend((0..cb).map(|i| [0.0, 255.0 - ramp(i, cb), 255.0]));
    wheel.extend((0..bm).map(|i| [ramp(i, bm), 0.0, 255.0]));
    wheel.extend((0..mr).map(|i| [255.0, 0.0, 255.0 - ramp(i, mr)]));
    wheel
}

/// The colour of flow `(u, v)` already divided by the normalising radius.
pub fn flow_colour(wheel: &[[f64; 3]], u: f64, v: f64) -> [u8; 3] {
    if !(u.is_finite() && v.is_finite()) {
        return [0, 0, 0];
    }
    let n = wheel.len();
    let rad = u.hypot(v);
    let a = (-v).atan2(-u) / std::f64::consts::PI;
    let fk = (a + 1.0) / 2.0 * (n - 1) as f64;
    let k0 = fk.floor() as usize % n;
    let k1 = (k0 + 1) % n;
    let f = fk - fk.floor();
    let mut out = [0u8; 3];
    for c in 0..3 {
        let col = ((1.0 - f) * wheel[k0][c] + f * wheel[k1][c]) / 255.0;
        let col = if rad <= 1.0 {
            1.0 - rad * (1.0 - col)
        } else {
            col * 0.75
        };
        out[c] = (255.0 * col).floor() as u8;
    }
    out
}

/// Colours a flow field, normalising by `max_radius` or, if `None`, by its largest magnitude.
pub fn to_image(flow: &FlowField, max_radius: Option<f64>) -> image::RgbImage {
    let wheel = colour_wheel();
    let maxrad = max_radius.unwrap_or_else(|| {
        flow.data
            .iter()
            .filter(|f| f[0].is_finite() && f[1].is_finite())
            .map(|f| (f[0] as f64).hypot(f[1] as f64))
            .fold(0.0, f64::max)
    });
    let scale = if maxrad > 0.0 { 1.0 / maxrad } else { 1.0 };
    let mut img = image::RgbImage::new(flow.width as u32, flow.height as u32);
    for (i, px) in img.pixels_mut().enumerate() {
        let f = flow.data[i];
        px.0 = flow_colour(&wheel, f[0] as f64 * scale, f[1] as f64 * scale);
    }
    img
}

/// Writes the colour-coded flow as a PNG.
pub fn write_png(flow: &FlowField, max_radius: Option<f64>, path: &Path) -> Result<(), FlowError> {
    to_image(flow, max_radius)
        .save(path)
        .map_err(|e| FlowError::File {
            path: path.to_owned(),
            message: format!("cannot write flow PNG: {e}"),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wheel_has_55_colours_and_known_entries() {
        let w = colour_wheel();
        assert_eq!(w.len(), 55);
        assert_eq!(w[0], [255.0, 0.0, 0.0]);
        assert_eq!(w[15], [255.0, 255.0, 0.0]);
        assert_eq!(w[21], [0.0, 255.0, 0.0]);
        assert_eq!(w[25], [0.0, 255.0, 255.0]);
        assert_eq!(w[36], [0.0, 0.0, 255.0]);
        assert_eq!(w[49], [255.0, 0.0, 255.0]);
        assert_eq!(w[54], [255.0, 0.0, 43.0]);
    }

    #[test]
    fn directions_have_middlebury_colours() {
        let w = colour_wheel();
        // no motion is white
        assert_eq!(flow_colour(&w, 0.0, 0.0), [255, 255, 255]);
        // full-radius motion: right is red (atan2(-0.0, -1) = -pi picks the first wheel entry,
        // as Middlebury's C code does), left is cyan-blue, down orange-yellow, up blue-violet
        assert_eq!(flow_colour(&w, 1.0, 0.0), [255, 0, 0]);
        assert_eq!(flow_colour(&w, 1.0, -1e-12), [255, 0, 43]);
        assert_eq!(flow_colour(&w, -1.0, 0.0), [0, 209, 255]);
        assert_eq!(flow_colour(&w, 0.0, 1.0), [255, 229, 0]);
        assert_eq!(flow_colour(&w, 0.0, -1.0), [88, 0, 255]);
        // half radius blends toward white, beyond the radius it darkens
        assert_eq!(flow_colour(&w, 0.5, 0.0), [255, 127, 127]);
        assert_eq!(flow_colour(&w, 2.0, 0.0), [191, 0, 0]);
    }

    #[test]
    fn image_normalises_by_largest_flow() {
        let f = FlowField::from_fn(2, 1, |x, _| [if x == 0 { 4.0 } else { 2.0 }, 0.0]);
        let img = to_image(&f, None);
        assert_eq!(img.get_pixel(0, 0).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(1, 0).0, [255, 127, 127]);
    }
}
