//! Reading and writing images and maps.
//!
//! - [`read_gray`]: PNG, PGM/PPM (binary or ASCII) and JPEG, any bit depth; colour is
//!   converted to grey with the ITU-R BT.601 luma weights (0.299 R + 0.587 G + 0.114 B,
//!   rounded; as OpenCV and PIL do),
//!   16-bit images are scaled to 8 bits, palette images are expanded first.
//! - [`write_png`] (grey) and [`write_rgb_png`] (colour, e.g. a coloured disparity map);
//!   in memory, [`encode_gray_alpha_png`] and [`encode_jpeg`] (the rover's products).
//! - [`read_pfm`] / [`write_pfm`]: the Middlebury float map format (`Pf`, one channel).
//!   In memory an unknown value is NaN. On reading, NaN and ±infinity both become NaN;
//!   on writing, NaN (and any non-finite value) is written as `+inf`, as the Middlebury
//!   tools expect. Rows are stored bottom to top, as the format says; both byte orders
//!   are read, little-endian is written.
//!
//! Every function returns a [`VisionError`] naming the file and what is wrong with it
//! (missing, truncated, not an image, wrong header...). None of them panics on bad input.
//!
//! ```no_run
//! use vap_vision::image::{FloatMap, GrayImage};
//! use vap_vision::io::{read_gray, read_pfm, write_pfm, write_png};
//! # fn main() -> Result<(), vap_vision::VisionError> {
//! let left: GrayImage = read_gray("left.png")?;
//! write_png("copy.png", &left)?;
//! let disparity = FloatMap::filled(left.width, left.height, f32::NAN);
//! write_pfm("disp.pfm", &disparity)?;
//! let back: FloatMap = read_pfm("disp.pfm")?;
//! # Ok(()) }
//! ```

use std::io::{BufWriter, Write};
use std::path::Path;

use crate::error::VisionError;
use crate::image::{FloatMap, GrayImage};

/// Reads an image file (PNG, PGM, PPM, JPEG) as an 8-bit grey image.
pub fn read_gray(path: impl AsRef<Path>) -> Result<GrayImage, VisionError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| VisionError::io(path, e))?;
    decode_gray(&bytes).map_err(|message| VisionError::format(path, message))
}

/// Decodes an in-memory image file (PNG, PGM, PPM, JPEG) as an 8-bit grey image.
/// The error is a plain description of what is wrong.
pub fn decode_gray(bytes: &[u8]) -> Result<GrayImage, String> {
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| format!("cannot read: {e}"))?;
    if reader.format().is_none() {
        return Err("not a PNG, PGM/PPM or JPEG file (unrecognised header)".into());
    }
    let decoded = reader.decode().map_err(|e| format!("cannot decode image: {e}"))?;
    let (width, height) = (decoded.width(), decoded.height());
    if width == 0 || height == 0 {
        return Err(format!("image is empty ({width}x{height})"));
    }
    let data = if decoded.color().has_color() {
        // ITU-R BT.601 luma, rounded, as OpenCV and PIL convert colour to grey.
        decoded
            .into_rgb8()
            .pixels()
            .map(|p| {
                let [r, g, b] = p.0;
                ((299 * r as u32 + 587 * g as u32 + 114 * b as u32 + 500) / 1000) as u8
            })
            .collect()
    } else {
        decoded.into_luma8().into_raw()
    };
    Ok(GrayImage { width: width as usize, height: height as usize, data })
}

/// Writes an 8-bit grey PNG.
pub fn write_png(path: impl AsRef<Path>, image: &GrayImage) -> Result<(), VisionError> {
    check(image.width, image.height, image.data.len(), 1)?;
    save(path.as_ref(), &image.data, image.width, image.height, image::ExtendedColorType::L8)
}

/// Writes an 8-bit RGB PNG from `width * height * 3` interleaved bytes.
pub fn write_rgb_png(path: impl AsRef<Path>, width: usize, height: usize, rgb: &[u8]) -> Result<(), VisionError> {
    check(width, height, rgb.len(), 3)?;
    save(path.as_ref(), rgb, width, height, image::ExtendedColorType::Rgb8)
}

/// Encodes a grey image with an alpha channel (`width * height * 2` interleaved bytes:
/// grey, alpha) as PNG bytes in memory (a product sent home, a file to open).
pub fn encode_gray_alpha_png(width: usize, height: usize, la: &[u8]) -> Result<Vec<u8>, VisionError> {
    check(width, height, la.len(), 2)?;
    let mut out = Vec::new();
    let encoder = image::codecs::png::PngEncoder::new(&mut out);
    image::ImageEncoder::write_image(encoder, la, width as u32, height as u32, image::ExtendedColorType::La8)
        .map_err(|e| VisionError::InvalidParameter(format!("cannot encode PNG: {e}")))?;
    Ok(out)
}

/// Encodes a grey image as JPEG bytes in memory at `quality` (1-100).
pub fn encode_jpeg(image: &GrayImage, quality: u8) -> Result<Vec<u8>, VisionError> {
    check(image.width, image.height, image.data.len(), 1)?;
    if !(1..=100).contains(&quality) {
        return Err(VisionError::InvalidParameter(format!("JPEG quality {quality} is not in 1..=100")));
    }
    let mut out = Vec::new();
    let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality);
    image::ImageEncoder::write_image(
        encoder,
        &image.data,
        image.width as u32,
        image.height as u32,
        image::ExtendedColorType::L8,
    )
    .map_err(|e| VisionError::InvalidParameter(format!("cannot encode JPEG: {e}")))?;
    Ok(out)
}

fn check(width: usize, height: usize, len: usize, channels: usize) -> Result<(), VisionError> {
    if width == 0 || height == 0 || width > u32::MAX as usize || height > u32::MAX as usize {
        return Err(VisionError::InvalidParameter(format!("cannot write a {width}x{height} image")));
    }
    if width * height * channels != len {
        return Err(VisionError::BadData { width, height, expected: width * height * channels, len });
    }
    Ok(())
}

fn save(
    path: &Path,
    data: &[u8],
    width: usize,
    height: usize,
    color: image::ExtendedColorType,
) -> Result<(), VisionError> {
    let file = std::fs::File::create(path).map_err(|e| VisionError::io(path, e))?;
    let mut out = BufWriter::new(file);
    let encoder = image::codecs::png::PngEncoder::new(&mut out);
    image::ImageEncoder::write_image(encoder, data, width as u32, height as u32, color)
        .map_err(|e| VisionError::format(path, format!("cannot encode PNG: {e}")))?;
    out.flush().map_err(|e| VisionError::io(path, e))
}

/// Reads a PFM float map (`Pf`, one channel; a colour `PF` file is read as the mean
/// of its three channels). NaN and infinities become NaN (unknown).
pub fn read_pfm(path: impl AsRef<Path>) -> Result<FloatMap, VisionError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| VisionError::io(path, e))?;
    decode_pfm(&bytes).map_err(|message| VisionError::format(path, message))
}

/// Decodes an in-memory PFM file; see [`read_pfm`].
pub fn decode_pfm(bytes: &[u8]) -> Result<FloatMap, String> {
    let mut pos = 0usize;
    let mut token = || -> Result<String, String> {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            return Err("truncated PFM header".into());
        }
        let t = String::from_utf8_lossy(&bytes[start..pos]).into_owned();
        Ok(t)
    };
    let magic = token()?;
    let channels = match magic.as_str() {
        "Pf" => 1,
        "PF" => 3,
        _ => {
            return Err(format!("not a PFM file (magic {magic:?}, expected \"Pf\" or \"PF\")"));
        }
    };
    let width: usize = token()?.parse().map_err(|_| "PFM width is not a number".to_string())?;
    let height: usize = token()?.parse().map_err(|_| "PFM height is not a number".to_string())?;
    let scale: f64 = token()?.parse().map_err(|_| "PFM scale is not a number".to_string())?;
    if width == 0 || height == 0 {
        return Err(format!("PFM image is empty ({width}x{height})"));
    }
    if scale == 0.0 || !scale.is_finite() {
        return Err(format!("PFM scale {scale} is invalid (must be non-zero)"));
    }
    let little = scale < 0.0;
    // Exactly one whitespace byte separates the header from the data.
    let data_start = pos + 1;
    let needed = width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(4 * channels))
        .ok_or_else(|| format!("PFM size {width}x{height} is too large"))?;
    if bytes.len() < data_start || bytes.len() - data_start < needed {
        return Err(format!(
            "truncated PFM data: {width}x{height}x{channels} floats need {needed} bytes, found {}",
            bytes.len().saturating_sub(data_start)
        ));
    }
    let raw = &bytes[data_start..data_start + needed];
    let mut data = vec![0f32; width * height];
    for (i, chunk) in raw.chunks_exact(4 * channels).enumerate() {
        let mut sum = 0f32;
        for c in chunk.chunks_exact(4) {
            let b = [c[0], c[1], c[2], c[3]];
            sum += if little { f32::from_le_bytes(b) } else { f32::from_be_bytes(b) };
        }
        let v = sum / channels as f32;
        // File rows run bottom to top.
        let (fx, fy) = (i % width, i / width);
        data[(height - 1 - fy) * width + fx] = if v.is_finite() { v } else { f32::NAN };
    }
    Ok(FloatMap { width, height, data })
}

/// Writes a one-channel little-endian PFM; unknown (non-finite) values are written as `+inf`.
pub fn write_pfm(path: impl AsRef<Path>, map: &FloatMap) -> Result<(), VisionError> {
    let path = path.as_ref();
    check(map.width, map.height, map.data.len(), 1)?;
    let file = std::fs::File::create(path).map_err(|e| VisionError::io(path, e))?;
    let mut out = BufWriter::new(file);
    let mut body = Vec::with_capacity(map.data.len() * 4 + 32);
    body.extend_from_slice(format!("Pf\n{} {}\n-1\n", map.width, map.height).as_bytes());
    for y in (0..map.height).rev() {
        for &v in &map.data[y * map.width..(y + 1) * map.width] {
            let v = if v.is_finite() { v } else { f32::INFINITY };
            body.extend_from_slice(&v.to_le_bytes());
        }
    }
    out.write_all(&body).map_err(|e| VisionError::io(path, e))?;
    out.flush().map_err(|e| VisionError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        let img = GrayImage::from_fn(13, 7, |x, y| (x * 19 + y * 3) as u8);
        write_png(&p, &img).unwrap();
        assert_eq!(read_gray(&p).unwrap(), img);
    }

    #[test]
    fn pfm_round_trip_with_unknowns() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.pfm");
        let mut m = FloatMap::from_fn(5, 3, |x, y| x as f32 * 0.25 - y as f32);
        m.set(1, 2, f32::NAN);
        m.set(3, 0, f32::INFINITY);
        write_pfm(&p, &m).unwrap();
        let back = read_pfm(&p).unwrap();
        assert_eq!((back.width, back.height), (5, 3));
        for (i, (&a, &b)) in m.data.iter().zip(&back.data).enumerate() {
            if a.is_finite() {
                assert_eq!(a, b, "value {i}");
            } else {
                assert!(b.is_nan(), "value {i} should be unknown");
            }
        }
    }

    #[test]
    fn pfm_reads_big_endian_and_orientation() {
        // 2x2 big-endian: file rows bottom to top.
        let mut bytes = b"Pf\n2 2\n1.0\n".to_vec();
        for v in [1.0f32, 2.0, 3.0, 4.0] {
            bytes.extend_from_slice(&v.to_be_bytes());
        }
        let m = decode_pfm(&bytes).unwrap();
        assert_eq!(m.data, vec![3.0, 4.0, 1.0, 2.0]);
    }

    #[test]
    fn bad_files_are_clear_errors() {
        assert!(decode_pfm(b"P5\n2 2\n255\n").unwrap_err().contains("not a PFM"));
        assert!(decode_pfm(b"Pf\n2 2\n-1\n\0\0\0\0").unwrap_err().contains("truncated"));
        assert!(decode_pfm(b"Pf\n2").unwrap_err().contains("truncated"));
        assert!(decode_pfm(b"Pf\nx 2\n-1\n").unwrap_err().contains("width"));
        assert!(decode_gray(b"hello world").is_err());
        // A truncated PNG.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        write_png(&p, &GrayImage::filled(64, 64, 9)).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert!(decode_gray(&bytes[..bytes.len() / 2]).is_err());
        let e = read_gray(dir.path().join("missing.png")).unwrap_err();
        assert!(e.to_string().contains("missing.png"));
    }

    #[test]
    fn ppm_colour_becomes_grey() {
        let mut bytes = b"P6\n2 1\n255\n".to_vec();
        bytes.extend_from_slice(&[255, 255, 255, 255, 0, 0]);
        let g = decode_gray(&bytes).unwrap();
        assert_eq!(g.data[0], 255);
        assert_eq!(g.data[1], 76, "red (BT.601: 0.299 x 255)");
    }

    #[test]
    fn in_memory_products_decode_back() {
        let img = GrayImage { width: 16, height: 8, data: (0..128).map(|i| (i * 2) as u8).collect() };
        let jpeg = encode_jpeg(&img, 90).unwrap();
        assert_eq!(&jpeg[..2], &[0xff, 0xd8], "a JPEG's start of image");
        let back = decode_gray(&jpeg).unwrap();
        assert_eq!((back.width, back.height), (16, 8));
        let worst = back.data.iter().zip(&img.data).map(|(a, b)| (*a as i32 - *b as i32).abs()).max().unwrap();
        assert!(worst <= 12, "lossy but close at quality 90: {worst}");
        assert!(encode_jpeg(&img, 0).is_err());
        let la: Vec<u8> = (0..128).flat_map(|i| [i as u8, if i % 2 == 0 { 255 } else { 0 }]).collect();
        let png = encode_gray_alpha_png(16, 8, &la).unwrap();
        assert_eq!(decode_gray(&png).unwrap().data[..4], [0, 1, 2, 3], "lossless grey");
        assert!(encode_gray_alpha_png(16, 8, &la[..10]).is_err());
    }
}
