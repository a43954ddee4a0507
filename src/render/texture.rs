//! UV textures with bilinear sampling (docs/conventions.md, "Rendering": texel centres and UV
//! orientation), and the derivatives the renderer needs: with respect to the UV and to texels.

use nalgebra::Vector2;

use super::RenderError;

/// Linear-RGB texels, row-major, row 0 at the top (v = 1).
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    pub width: u32,
    pub height: u32,
    pub texels: Vec<[f64; 3]>,
}

/// The four texels a bilinear sample reads and their weights.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Footprint {
    pub texel: [u32; 4],
    pub weight: [f64; 4],
}

impl Texture {
    pub fn new(width: u32, height: u32, texels: Vec<[f64; 3]>) -> Result<Self, RenderError> {
        if width == 0 || height == 0 || texels.len() != width as usize * height as usize {
            return Err(RenderError::Albedo(format!(
                "texture of {width}x{height} needs {} texels, got {}",
                width as usize * height as usize,
                texels.len()
            )));
        }
        Ok(Self {
            width,
            height,
            texels,
        })
    }

    /// Bilinear sample at `uv`, clamped at the borders.
    pub(crate) fn sample_colour(&self, uv: &Vector2<f64>) -> [f64; 3] {
        let (w, h) = (self.width as f64, self.height as f64);
        // Clamping into [0, size - 1] before truncating gives the border-clamped bilinear
        // sample without a `floor` call (which is a libm call on baseline x86-64): below 0 or
        // above size - 1 both taps land on the border texel either way.
        let s = (uv.x * w - 0.5).clamp(0.0, w - 1.0);
        let t = ((1.0 - uv.y) * h - 0.5).clamp(0.0, h - 1.0);
        let (x0, y0) = (s as usize, t as usize);
        let (fs, ft) = (s - x0 as f64, t - y0 as f64);
        let x1 = (x0 + 1).min(self.width as usize - 1);
        let y1 = (y0 + 1).min(self.height as usize - 1);
        let row = self.width as usize;
        let (c00, c10) = (self.texels[y0 * row + x0], self.texels[y0 * row + x1]);
        let (c01, c11) = (self.texels[y1 * row + x0], self.texels[y1 * row + x1]);
        std::array::from_fn(|ch| {
            let top = c00[ch] + fs * (c10[ch] - c00[ch]);
            let bottom = c01[ch] + fs * (c11[ch] - c01[ch]);
            top + ft * (bottom - top)
        })
    }

    /// Bilinear sample at `uv`, clamped at the borders, with d colour / d uv (columns u, v).
    pub(crate) fn sample(&self, uv: &Vector2<f64>) -> ([f64; 3], [[f64; 2]; 3], Footprint) {
        let (w, h) = (self.width as f64, self.height as f64);
        // Continuous texel coordinates with texel centres at integers.
        let s = uv.x * w - 0.5;
        let t = (1.0 - uv.y) * h - 0.5;
        let s0 = s.floor();
        let t0 = t.floor();
        let fs = s - s0;
        let ft = t - t0;
        let clamp_x = |i: f64| i.clamp(0.0, w - 1.0) as u32;
        let clamp_y = |i: f64| i.clamp(0.0, h - 1.0) as u32;
        let (x0, x1) = (clamp_x(s0), clamp_x(s0 + 1.0));
        let (y0, y1) = (clamp_y(t0), clamp_y(t0 + 1.0));
        let idx = |x: u32, y: u32| y * self.width + x;
        let texel = [idx(x0, y0), idx(x1, y0), idx(x0, y1), idx(x1, y1)];
        let weight = [
            (1.0 - fs) * (1.0 - ft),
            fs * (1.0 - ft),
            (1.0 - fs) * ft,
            fs * ft,
        ];
        let c = texel.map(|i| self.texels[i as usize]);
        let mut colour = [0.0; 3];
        let mut d_uv = [[0.0; 2]; 3];
        for ch in 0..3 {
            colour[ch] = (0..4).map(|k| weight[k] * c[k][ch]).sum();
            let ds = (1.0 - ft) * (c[1][ch] - c[0][ch]) + ft * (c[3][ch] - c[2][ch]);
            let dt = (1.0 - fs) * (c[2][ch] - c[0][ch]) + fs * (c[3][ch] - c[1][ch]);
            d_uv[ch] = [ds * w, -dt * h];
        }
        (colour, d_uv, Footprint { texel, weight })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker() -> Texture {
        let texels = (0..12)
            .map(|i| [i as f64, (i * i) as f64 * 0.1, 1.0 - i as f64 * 0.05])
            .collect();
        Texture::new(4, 3, texels).unwrap()
    }

    #[test]
    fn texel_centres_are_exact() {
        let t = checker();
        for y in 0..3 {
            for x in 0..4 {
                let uv = Vector2::new((x as f64 + 0.5) / 4.0, 1.0 - (y as f64 + 0.5) / 3.0);
                let (c, _, _) = t.sample(&uv);
                let want = t.texels[y * 4 + x];
                for ch in 0..3 {
                    assert!((c[ch] - want[ch]).abs() < 1e-12);
                }
            }
        }
    }

    /// `sample`'s d colour / d uv at `uv` against central differences.
    fn assert_uv_derivative_matches(t: &Texture, uv: Vector2<f64>) {
        let (_, d, _) = t.sample(&uv);
        let h = 1e-7;
        for a in 0..2 {
            let mut e = Vector2::zeros();
            e[a] = h;
            let (p, _, _) = t.sample(&(uv + e));
            let (m, _, _) = t.sample(&(uv - e));
            for ch in 0..3 {
                let fd = (p[ch] - m[ch]) / (2.0 * h);
                assert!(
                    (fd - d[ch][a]).abs() < 1e-5 * (1.0 + fd.abs()),
                    "{uv:?} {a}: {fd} {}",
                    d[ch][a]
                );
            }
        }
    }

    #[test]
    fn uv_derivative_matches_finite_differences() {
        assert_uv_derivative_matches(&checker(), Vector2::new(0.41, 0.57));
    }

    #[test]
    fn clamped_samples_have_the_clamped_derivative() {
        // Beyond each border (texel coordinates below 0 and above size - 1) the sample is
        // constant along that axis: its derivative is zero there and matches differences.
        let t = checker();
        for uv in [
            Vector2::new(0.02, 0.57),
            Vector2::new(0.98, 0.57),
            Vector2::new(0.41, 0.05),
            Vector2::new(0.41, 0.95),
            Vector2::new(-0.3, 1.4),
        ] {
            let (c, _, fp) = t.sample(&uv);
            let lean = t.sample_colour(&uv);
            assert!(
                (0..3).all(|ch| (c[ch] - lean[ch]).abs() < 1e-12),
                "{c:?} {lean:?}"
            );
            let total: f64 = fp.weight.iter().sum();
            assert!((total - 1.0).abs() < 1e-12);
            assert_uv_derivative_matches(&t, uv);
        }
        // Below the border along u only: u's derivative vanishes, v's does not.
        let (_, d, _) = t.sample(&Vector2::new(0.02, 0.57));
        assert!(d.iter().all(|c| c[0] == 0.0) && d.iter().any(|c| c[1] != 0.0));
    }

    #[test]
    fn wrong_texel_count_is_an_error() {
        assert!(Texture::new(2, 2, vec![[0.0; 3]; 3]).is_err());
    }
}
