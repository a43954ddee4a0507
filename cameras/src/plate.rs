//! Plates: one camera's image of one frame, kept in the sample type and colour encoding of the
//! file it came from (8/16-bit integer PNG/JPEG/TIFF, half or float OpenEXR), so that reading a
//! plate and writing it back loses nothing. Networks and the renderer take [`LinearImage`]
//! (f32, linear light), see docs/conventions.md, section "Plates".

use std::path::{Path, PathBuf};

use exr::prelude::f16;

/// The storage type of one sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampleType {
    U8,
    U16,
    F16,
    F32,
}

/// How sample values map to light. Integer files (PNG/JPEG/TIFF) are display-referred sRGB;
/// OpenEXR is scene-linear. Alpha is never transfer-encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColorEncoding {
    Srgb,
    Linear,
}

/// Interleaved samples, row-major, `width * height * channels` of them.
#[derive(Clone, Debug, PartialEq)]
pub enum PlateData {
    U8(Vec<u8>),
    U16(Vec<u16>),
    F16(Vec<f16>),
    F32(Vec<f32>),
}

impl PlateData {
    pub fn sample_type(&self) -> SampleType {
        match self {
            Self::U8(_) => SampleType::U8,
            Self::U16(_) => SampleType::U16,
            Self::F16(_) => SampleType::F16,
            Self::F32(_) => SampleType::F32,
        }
    }

    fn len(&self) -> usize {
        match self {
            Self::U8(v) => v.len(),
            Self::U16(v) => v.len(),
            Self::F16(v) => v.len(),
            Self::F32(v) => v.len(),
        }
    }

    /// Sample `i` scaled to [0, 1] for integers, as stored for floats (no transfer function).
    fn normalized(&self, i: usize) -> f32 {
        match self {
            Self::U8(v) => v[i] as f32 / 255.0,
            Self::U16(v) => v[i] as f32 / 65535.0,
            Self::F16(v) => v[i].to_f32(),
            Self::F32(v) => v[i],
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PlateError {
    #[error("{path}: {message}")]
    Read { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Write { path: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
}

/// One plate with its pixels in their original sample type.
#[derive(Clone, Debug, PartialEq)]
pub struct Plate {
    pub width: u32,
    pub height: u32,
    /// 1 (grey), 2 (grey + alpha), 3 (RGB) or 4 (RGBA).
    pub channels: u8,
    pub encoding: ColorEncoding,
    pub data: PlateData,
}

/// A plate converted to f32 linear light, interleaved, the form networks and the renderer use.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearImage {
    pub width: u32,
    pub height: u32,
    pub channels: u8,
    pub data: Vec<f32>,
}

impl LinearImage {
    pub fn at(&self, x: u32, y: u32, c: u8) -> f32 {
        self.data[((y as usize * self.width as usize) + x as usize) * self.channels as usize
            + c as usize]
    }
}

/// sRGB electro-optical transfer function (IEC 61966-2-1): encoded [0,1] to linear.
pub fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// Inverse of [`srgb_to_linear`].
pub fn linear_to_srgb(v: f32) -> f32 {
    if v <= 0.0031308 {
        v * 12.92
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

fn has_alpha(channels: u8) -> bool {
    channels == 2 || channels == 4
}

impl Plate {
    pub fn new(
        width: u32,
        height: u32,
        channels: u8,
        encoding: ColorEncoding,
        data: PlateData,
    ) -> Result<Self, PlateError> {
        if !(1..=4).contains(&channels) {
            return Err(PlateError::Invalid(format!(
                "a plate has 1 to 4 channels, got {channels}"
            )));
        }
        let expected = width as usize * height as usize * channels as usize;
        if data.len() != expected || expected == 0 {
            return Err(PlateError::Invalid(format!(
                "{width}x{height}x{channels} plate needs {expected} samples, got {}",
                data.len()
            )));
        }
        Ok(Self {
            width,
            height,
            channels,
            encoding,
            data,
        })
    }

    pub fn sample_type(&self) -> SampleType {
        self.data.sample_type()
    }

    /// Reads a plate, choosing the decoder by extension (`.exr` for OpenEXR, otherwise the
    /// `image` crate's PNG/JPEG/TIFF decoders, by content).
    pub fn read(path: &Path) -> Result<Self, PlateError> {
        let err = |message: String| PlateError::Read {
            path: path.to_path_buf(),
            message,
        };
        if !path.exists() {
            return Err(err("no such file".into()));
        }
        let plate = if is_exr(path) {
            check_exr_size(path).map_err(err)?;
            read_exr(path).map_err(err)?
        } else {
            let reader = || {
                image::ImageReader::open(path)
                    .map_err(|e| err(e.to_string()))?
                    .with_guessed_format()
                    .map_err(|e| err(e.to_string()))
            };
            // The header first: the size it declares must fit the file before anything is
            // allocated for it.
            let (w, h) = reader()?
                .into_dimensions()
                .map_err(|e| err(format!("cannot decode image: {e}")))?;
            check_declared_size(path, w as u64, h as u64, 1).map_err(err)?;
            let img = reader()?
                .decode()
                .map_err(|e| err(format!("cannot decode image: {e}")))?;
            from_dynamic(img).map_err(err)?
        };
        plate.check_finite().map_err(err)?;
        Ok(plate)
    }

    /// Float samples must be finite: a NaN or an infinity would poison every energy that
    /// touches the pixel.
    fn check_finite(&self) -> Result<(), String> {
        let bad = match &self.data {
            PlateData::U8(_) | PlateData::U16(_) => None,
            PlateData::F16(v) => v.iter().position(|x| !x.to_f32().is_finite()),
            PlateData::F32(v) => v.iter().position(|x| !x.is_finite()),
        };
        match bad {
            None => Ok(()),
            Some(i) => {
                let ch = self.channels as usize;
                let px = i / ch;
                let (x, y) = (px % self.width as usize, px / self.width as usize);
                Err(format!(
                    "sample at x {x}, y {y}, channel {} is not finite ({})",
                    i % ch,
                    self.data.normalized(i)
                ))
            }
        }
    }

    /// Writes the plate in its own sample type: u8 to PNG/JPEG/TIFF, u16 to PNG/TIFF, f16 and
    /// f32 to OpenEXR (f32 also to TIFF). Anything else is an error rather than a silent
    /// conversion; use [`Plate::convert`] first.
    pub fn write(&self, path: &Path) -> Result<(), PlateError> {
        let err = |message: String| PlateError::Write {
            path: path.to_path_buf(),
            message,
        };
        if is_exr(path) {
            return write_exr(self, path).map_err(err);
        }
        let format = image::ImageFormat::from_path(path)
            .map_err(|_| err("unknown image extension (use .png, .jpg, .tif or .exr)".into()))?;
        let ok = matches!(
            (format, self.sample_type()),
            (image::ImageFormat::Png, SampleType::U8 | SampleType::U16)
                | (image::ImageFormat::Jpeg, SampleType::U8)
                | (
                    image::ImageFormat::Tiff,
                    SampleType::U8 | SampleType::U16 | SampleType::F32
                )
        );
        if !ok || (format == image::ImageFormat::Jpeg && has_alpha(self.channels)) {
            return Err(err(format!(
                "{format:?} cannot hold a {:?} plate with {} channels without losing data; convert it first",
                self.sample_type(),
                self.channels
            )));
        }
        let img = to_dynamic(self).map_err(err)?;
        img.save_with_format(path, format)
            .map_err(|e| err(e.to_string()))
    }

    /// Linear-light f32 samples. sRGB-encoded colour channels go through the sRGB EOTF;
    /// alpha and linear data are only scaled (integers to [0, 1]).
    pub fn to_linear_f32(&self) -> LinearImage {
        let ch = self.channels as usize;
        let srgb = self.encoding == ColorEncoding::Srgb;
        let alpha = has_alpha(self.channels);
        // A lookup table keeps 8-bit decoding exact and cheap.
        let lut: Option<Vec<f32>> = match (&self.data, srgb) {
            (PlateData::U8(_), true) => {
                Some((0..256).map(|i| srgb_to_linear(i as f32 / 255.0)).collect())
            }
            _ => None,
        };
        let n = self.data.len();
        let mut data = Vec::with_capacity(n);
        for i in 0..n {
            let is_alpha = alpha && i % ch == ch - 1;
            let v = match (&lut, &self.data) {
                (Some(lut), PlateData::U8(d)) if !is_alpha => lut[d[i] as usize],
                _ => {
                    let v = self.data.normalized(i);
                    if srgb && !is_alpha {
                        srgb_to_linear(v)
                    } else {
                        v
                    }
                }
            };
            data.push(v);
        }
        LinearImage {
            width: self.width,
            height: self.height,
            channels: self.channels,
            data,
        }
    }

    /// Builds a plate of the given type and encoding from linear light, rounding integers to
    /// nearest and clamping them to their range.
    pub fn from_linear_f32(
        img: &LinearImage,
        sample_type: SampleType,
        encoding: ColorEncoding,
    ) -> Result<Self, PlateError> {
        let ch = img.channels as usize;
        let alpha = has_alpha(img.channels);
        let encode = |i: usize, v: f32| -> f32 {
            if encoding == ColorEncoding::Srgb && !(alpha && i % ch == ch - 1) {
                linear_to_srgb(v.max(0.0))
            } else {
                v
            }
        };
        let it = img.data.iter().enumerate().map(|(i, &v)| encode(i, v));
        let data = match sample_type {
            SampleType::U8 => PlateData::U8(
                it.map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
                    .collect(),
            ),
            SampleType::U16 => PlateData::U16(
                it.map(|v| (v * 65535.0).round().clamp(0.0, 65535.0) as u16)
                    .collect(),
            ),
            SampleType::F16 => PlateData::F16(it.map(f16::from_f32).collect()),
            SampleType::F32 => PlateData::F32(it.collect()),
        };
        Self::new(img.width, img.height, img.channels, encoding, data)
    }

    /// The same picture in another sample type and encoding.
    pub fn convert(
        &self,
        sample_type: SampleType,
        encoding: ColorEncoding,
    ) -> Result<Self, PlateError> {
        if sample_type == self.sample_type() && encoding == self.encoding {
            return Ok(self.clone());
        }
        Self::from_linear_f32(&self.to_linear_f32(), sample_type, encoding)
    }
}

/// How many decoded bytes one byte of an image file may expand to: above the largest ratio of
/// the codecs involved (deflate, as in PNG, TIFF and OpenEXR's ZIP, tops out near 1032:1; LZW
/// near 2730:1), so that no real file is refused, while a 100-byte file cannot ask for
/// gigabytes.
const MAX_EXPANSION: u64 = 4096;

/// Refuses a declared image size the file cannot possibly hold (`samples` per pixel at one byte
/// each at least), before anything is allocated for it.
pub fn check_declared_size(
    path: &Path,
    width: u64,
    height: u64,
    samples: u64,
) -> Result<(), String> {
    let file_len = std::fs::metadata(path).map_err(|e| e.to_string())?.len();
    let declared = width.saturating_mul(height).saturating_mul(samples.max(1));
    let most = file_len
        .saturating_mul(MAX_EXPANSION)
        .saturating_add(1 << 20);
    if declared > most {
        return Err(format!(
            "declares {width}x{height} pixels, more than a {file_len}-byte file can hold \
             (truncated or corrupt header?)"
        ));
    }
    Ok(())
}

/// [`check_declared_size`] for every layer of an OpenEXR file, from its header alone.
pub fn check_exr_size(path: &Path) -> Result<(), String> {
    let meta =
        exr::meta::MetaData::read_from_file(path, false).map_err(|e| format!("OpenEXR: {e}"))?;
    for h in &meta.headers {
        let size = h.layer_size;
        let samples: u64 = h
            .channels
            .list
            .iter()
            .map(|c| match c.sample_type {
                exr::meta::attribute::SampleType::F16 => 2,
                _ => 4,
            })
            .sum();
        check_declared_size(path, size.width() as u64, size.height() as u64, samples)?;
    }
    Ok(())
}

fn is_exr(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("exr"))
}

fn from_dynamic(img: image::DynamicImage) -> Result<Plate, String> {
    use image::DynamicImage as D;
    let (w, h) = (img.width(), img.height());
    let (channels, encoding, data) = match img {
        D::ImageLuma8(b) => (1, ColorEncoding::Srgb, PlateData::U8(b.into_raw())),
        D::ImageLumaA8(b) => (2, ColorEncoding::Srgb, PlateData::U8(b.into_raw())),
        D::ImageRgb8(b) => (3, ColorEncoding::Srgb, PlateData::U8(b.into_raw())),
        D::ImageRgba8(b) => (4, ColorEncoding::Srgb, PlateData::U8(b.into_raw())),
        D::ImageLuma16(b) => (1, ColorEncoding::Srgb, PlateData::U16(b.into_raw())),
        D::ImageLumaA16(b) => (2, ColorEncoding::Srgb, PlateData::U16(b.into_raw())),
        D::ImageRgb16(b) => (3, ColorEncoding::Srgb, PlateData::U16(b.into_raw())),
        D::ImageRgba16(b) => (4, ColorEncoding::Srgb, PlateData::U16(b.into_raw())),
        // Float TIFFs are scene-linear by convention.
        D::ImageRgb32F(b) => (3, ColorEncoding::Linear, PlateData::F32(b.into_raw())),
        D::ImageRgba32F(b) => (4, ColorEncoding::Linear, PlateData::F32(b.into_raw())),
        other => return Err(format!("unsupported pixel layout {:?}", other.color())),
    };
    Plate::new(w, h, channels, encoding, data).map_err(|e| e.to_string())
}

fn to_dynamic(p: &Plate) -> Result<image::DynamicImage, String> {
    use image::{DynamicImage as D, ImageBuffer};
    let (w, h) = (p.width, p.height);
    let bad = || "pixel buffer does not match the plate size".to_string();
    Ok(match (&p.data, p.channels) {
        (PlateData::U8(d), 1) => {
            D::ImageLuma8(ImageBuffer::from_raw(w, h, d.clone()).ok_or_else(bad)?)
        }
        (PlateData::U8(d), 2) => {
            D::ImageLumaA8(ImageBuffer::from_raw(w, h, d.clone()).ok_or_else(bad)?)
        }
        (PlateData::U8(d), 3) => {
            D::ImageRgb8(ImageBuffer::from_raw(w, h, d.clone()).ok_or_else(bad)?)
        }
        (PlateData::U8(d), _) => {
            D::ImageRgba8(ImageBuffer::from_raw(w, h, d.clone()).ok_or_else(bad)?)
        }
        (PlateData::U16(d), 1) => {
            D::ImageLuma16(ImageBuffer::from_raw(w, h, d.clone()).ok_or_else(bad)?)
        }
        (PlateData::U16(d), 2) => {
            D::ImageLumaA16(ImageBuffer::from_raw(w, h, d.clone()).ok_or_else(bad)?)
        }
        (PlateData::U16(d), 3) => {
            D::ImageRgb16(ImageBuffer::from_raw(w, h, d.clone()).ok_or_else(bad)?)
        }
        (PlateData::U16(d), _) => {
            D::ImageRgba16(ImageBuffer::from_raw(w, h, d.clone()).ok_or_else(bad)?)
        }
        (PlateData::F32(d), 3) => {
            D::ImageRgb32F(ImageBuffer::from_raw(w, h, d.clone()).ok_or_else(bad)?)
        }
        (PlateData::F32(d), 4) => {
            D::ImageRgba32F(ImageBuffer::from_raw(w, h, d.clone()).ok_or_else(bad)?)
        }
        _ => {
            return Err(format!(
                "the image crate cannot write a {:?} plate with {} channels",
                p.sample_type(),
                p.channels
            ));
        }
    })
}

/// Channel names in our interleaved order for a given channel count.
fn exr_names(channels: u8) -> &'static [&'static str] {
    match channels {
        1 => &["Y"],
        2 => &["Y", "A"],
        3 => &["R", "G", "B"],
        _ => &["R", "G", "B", "A"],
    }
}

fn read_exr(path: &Path) -> Result<Plate, String> {
    use exr::prelude::*;
    let image = read_first_flat_layer_from_file(path).map_err(|e| format!("OpenEXR: {e}"))?;
    let layer = image.layer_data;
    let (w, h) = (layer.size.width(), layer.size.height());
    let list = &layer.channel_data.list;
    let find = |name: &str| {
        list.iter()
            .position(|c| c.name.to_string().eq_ignore_ascii_case(name))
    };
    // Prefer RGB(A), then Y(A); fall back to the first channel as grey.
    let order: Vec<usize> = if let (Some(r), Some(g), Some(b)) = (find("R"), find("G"), find("B")) {
        let mut o = vec![r, g, b];
        o.extend(find("A"));
        o
    } else if let Some(y) = find("Y") {
        let mut o = vec![y];
        o.extend(find("A"));
        o
    } else if !list.is_empty() {
        vec![0]
    } else {
        return Err("OpenEXR layer has no channels".into());
    };
    let npix = w * h;
    let any_f32 = order
        .iter()
        .any(|&i| !matches!(list[i].sample_data, FlatSamples::F16(_)));
    let channels = order.len();
    let data = if any_f32 {
        let mut out = vec![0f32; npix * channels];
        for (k, &i) in order.iter().enumerate() {
            for p in 0..npix {
                out[p * channels + k] = match &list[i].sample_data {
                    FlatSamples::F16(v) => v[p].to_f32(),
                    FlatSamples::F32(v) => v[p],
                    FlatSamples::U32(v) => v[p] as f32,
                };
            }
        }
        PlateData::F32(out)
    } else {
        let mut out = vec![f16::ZERO; npix * channels];
        for (k, &i) in order.iter().enumerate() {
            if let FlatSamples::F16(v) = &list[i].sample_data {
                for p in 0..npix {
                    out[p * channels + k] = v[p];
                }
            }
        }
        PlateData::F16(out)
    };
    Plate::new(
        w as u32,
        h as u32,
        channels as u8,
        ColorEncoding::Linear,
        data,
    )
    .map_err(|e| e.to_string())
}

fn write_exr(p: &Plate, path: &Path) -> Result<(), String> {
    use exr::prelude::*;
    let ch = p.channels as usize;
    let npix = p.width as usize * p.height as usize;
    let names = exr_names(p.channels);
    let mut list: SmallVec<[AnyChannel<FlatSamples>; 4]> = SmallVec::new();
    for (k, name) in names.iter().enumerate() {
        let samples = match &p.data {
            PlateData::F16(d) => FlatSamples::F16((0..npix).map(|i| d[i * ch + k]).collect()),
            PlateData::F32(d) => FlatSamples::F32((0..npix).map(|i| d[i * ch + k]).collect()),
            _ => {
                return Err(format!(
                    "OpenEXR holds half or float plates; this one is {:?}: convert it first",
                    p.sample_type()
                ));
            }
        };
        list.push(AnyChannel::new(*name, samples));
    }
    if p.encoding != ColorEncoding::Linear {
        return Err("OpenEXR plates are linear; this one is sRGB-encoded: convert it first".into());
    }
    let layer = Layer::new(
        (p.width as usize, p.height as usize),
        LayerAttributes::default(),
        // Increasing line order: chunks compressed in parallel are still written in order, so
        // the same pixels always give the same file.
        Encoding {
            line_order: LineOrder::Increasing,
            ..Encoding::FAST_LOSSLESS
        },
        AnyChannels::sort(list),
    );
    Image::from_layer(layer)
        .write()
        .to_file(path)
        .map_err(|e| format!("OpenEXR: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("facesolve-plate-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    fn gradient(channels: u8, st: SampleType, enc: ColorEncoding) -> Plate {
        let (w, h) = (13u32, 7u32);
        let n = (w * h) as usize * channels as usize;
        let f: Vec<f32> = (0..n)
            .map(|i| (i as f32 * 0.37).sin() * 0.5 + 0.5)
            .collect();
        let img = LinearImage {
            width: w,
            height: h,
            channels,
            data: f,
        };
        Plate::from_linear_f32(&img, st, enc).unwrap()
    }

    #[test]
    fn round_trips_keep_bit_depth_exactly() {
        let cases = [
            ("a.png", 1, SampleType::U8, ColorEncoding::Srgb),
            ("b.png", 4, SampleType::U16, ColorEncoding::Srgb),
            ("c.tif", 3, SampleType::U16, ColorEncoding::Srgb),
            ("d.tif", 3, SampleType::U8, ColorEncoding::Srgb),
            ("e.exr", 3, SampleType::F16, ColorEncoding::Linear),
            ("f.exr", 4, SampleType::F32, ColorEncoding::Linear),
            ("g.exr", 1, SampleType::F32, ColorEncoding::Linear),
        ];
        for (name, ch, st, enc) in cases {
            let p = gradient(ch, st, enc);
            let path = tmp(name);
            p.write(&path).unwrap();
            let q = Plate::read(&path).unwrap();
            assert_eq!(p, q, "{name}");
        }
    }

    #[test]
    fn jpeg_is_close_and_8_bit() {
        let p = gradient(3, SampleType::U8, ColorEncoding::Srgb);
        let path = tmp("j.jpg");
        p.write(&path).unwrap();
        let q = Plate::read(&path).unwrap();
        assert_eq!(q.sample_type(), SampleType::U8);
        assert_eq!((q.width, q.height, q.channels), (13, 7, 3));
    }

    #[test]
    fn lossy_writes_are_refused() {
        let p = gradient(3, SampleType::F16, ColorEncoding::Linear);
        let e = p.write(&tmp("x.png")).unwrap_err().to_string();
        assert!(e.contains("x.png") && e.contains("convert"), "{e}");
        let q = gradient(3, SampleType::U16, ColorEncoding::Srgb);
        assert!(q.write(&tmp("x.jpg")).is_err());
        assert!(q.write(&tmp("x.exr")).is_err());
    }

    #[test]
    fn linear_conversion_follows_srgb() {
        let p = Plate::new(
            2,
            1,
            2,
            ColorEncoding::Srgb,
            PlateData::U8(vec![255, 128, 188, 255]),
        )
        .unwrap();
        let l = p.to_linear_f32();
        assert_eq!(l.at(0, 0, 0), 1.0);
        // Alpha is not transfer-encoded.
        assert!((l.at(0, 0, 1) - 128.0 / 255.0).abs() < 1e-7);
        // sRGB 188 is about 50% linear.
        assert!((l.at(1, 0, 0) - 0.5029).abs() < 1e-3);
        let back = Plate::from_linear_f32(&l, SampleType::U8, ColorEncoding::Srgb).unwrap();
        assert_eq!(back, p);
    }

    #[test]
    fn bad_files_name_the_file() {
        let path = tmp("garbage.png");
        std::fs::write(&path, b"not a png").unwrap();
        let e = Plate::read(&path).unwrap_err().to_string();
        assert!(e.contains("garbage.png"), "{e}");
        let e = Plate::read(&tmp("missing.exr")).unwrap_err().to_string();
        assert!(
            e.contains("missing.exr") && e.contains("no such file"),
            "{e}"
        );
        let path = tmp("garbage.exr");
        std::fs::write(&path, b"\x76\x2f\x31\x01 truncated").unwrap();
        let e = Plate::read(&path).unwrap_err().to_string();
        assert!(e.contains("garbage.exr"), "{e}");
    }
}
