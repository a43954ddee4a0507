//! OpenCV's Dense Inverse Search flow (Kroeger et al. 2016), the default plate flow engine.

use std::sync::Mutex;

use opencv::core::{Mat, Ptr, Vec2f};
use opencv::prelude::*;
use opencv::video;

use super::{FlowError, FlowField, OpticalFlow};
use crate::networks::crop::FloatImage;

/// DIS quality presets, as OpenCV names them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DisPreset {
    Ultrafast,
    Fast,
    Medium,
}

impl DisPreset {
    fn code(self) -> i32 {
        match self {
            DisPreset::Ultrafast => video::DISOpticalFlow_PRESET_ULTRAFAST,
            DisPreset::Fast => video::DISOpticalFlow_PRESET_FAST,
            DisPreset::Medium => video::DISOpticalFlow_PRESET_MEDIUM,
        }
    }
}

/// DIS optical flow on the 8-bit luma of the two images (OpenCV's DIS takes 8-bit grey only).
pub struct DisFlow {
    inner: Mutex<Ptr<video::DISOpticalFlow>>,
}

fn cv(e: opencv::Error) -> FlowError {
    FlowError::OpenCv(e.to_string())
}

impl DisFlow {
    pub fn new(preset: DisPreset) -> Result<Self, FlowError> {
        let inner = video::DISOpticalFlow::create(preset.code()).map_err(cv)?;
        Ok(DisFlow {
            inner: Mutex::new(inner),
        })
    }
}

/// Rec. 601 luma, rounded to 8 bits.
fn luma8(img: &FloatImage) -> Result<Vec<u8>, FlowError> {
    let n = img.width * img.height;
    if n == 0 || !(img.channels == 1 || img.channels == 3) {
        return Err(FlowError::BadImage(img.channels));
    }
    Ok((0..n)
        .map(|i| {
            let y = if img.channels == 1 {
                img.data[i]
            } else {
                let p = &img.data[i * 3..i * 3 + 3];
                0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]
            };
            y.round().clamp(0.0, 255.0) as u8
        })
        .collect())
}

impl OpticalFlow for DisFlow {
    fn flow(&self, a: &FloatImage, b: &FloatImage) -> Result<FlowField, FlowError> {
        if (a.width, a.height) != (b.width, b.height) {
            return Err(FlowError::SizeMismatch(
                a.width, a.height, b.width, b.height,
            ));
        }
        let (la, lb) = (luma8(a)?, luma8(b)?);
        let (rows, cols) = (a.height as i32, a.width as i32);
        let ma = Mat::new_rows_cols_with_data(rows, cols, &la).map_err(cv)?;
        let mb = Mat::new_rows_cols_with_data(rows, cols, &lb).map_err(cv)?;
        let mut flow = Mat::default();
        {
            let mut dis = self
                .inner
                .lock()
                .map_err(|_| FlowError::OpenCv("DIS state poisoned by an earlier panic".into()))?;
            dis.calc(&ma, &mb, &mut flow).map_err(cv)?;
        }
        let data = flow.data_typed::<Vec2f>().map_err(cv)?;
        Ok(FlowField {
            width: a.width,
            height: a.height,
            data: data.iter().map(|v| [v[0], v[1]]).collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_mismatched_sizes() {
        let dis = DisFlow::new(DisPreset::Ultrafast).unwrap();
        let e = dis
            .flow(&FloatImage::zeros(8, 8, 1), &FloatImage::zeros(9, 8, 1))
            .unwrap_err();
        assert!(e.to_string().contains("9x8"), "{e}");
        let e = dis
            .flow(&FloatImage::zeros(8, 8, 2), &FloatImage::zeros(8, 8, 2))
            .unwrap_err();
        assert!(matches!(e, FlowError::BadImage(2)));
    }
}
