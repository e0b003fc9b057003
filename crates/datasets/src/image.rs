//! PNG decoding to grayscale, and raw-buffer conversion (ROS encodings) to grayscale.

use measurement::{GrayImage, Pixels};
use std::fs::File;
use std::io::BufReader;
use std::path::Path;

/// Refuses a header size beyond [`calib::MAX_IMAGE_SIDE`] before its pixels are allocated.
fn bounded(width: u32, height: u32) -> Result<(u32, u32), String> {
    let max = calib::MAX_IMAGE_SIDE;
    if width > max || height > max {
        return Err(format!(
            "PNG header says {width}x{height} px, more than {max} px a side"
        ));
    }
    Ok((width, height))
}

/// Reads only the PNG header: (width, height).
pub(crate) fn png_size(path: &Path) -> Result<(u32, u32), String> {
    let f = File::open(path).map_err(|e| e.to_string())?;
    let mut dec = png::Decoder::new(BufReader::new(f));
    let info = dec
        .read_header_info()
        .map_err(|e| format!("not a PNG: {e}"))?;
    bounded(info.width, info.height)
}

/// Decodes a whole PNG file and drops the pixels: `Ok((width, height))` when every row
/// decodes, else why not (truncated file, corrupt data, bad checksum).
pub fn check_png(path: &Path) -> Result<(u32, u32), String> {
    let (mut reader, _, out) = read_png(path, png::Transformations::IDENTITY)?;
    // the image data must end cleanly (IEND after the last IDAT, checksums right)
    reader.finish().map_err(|e| format!("corrupt PNG: {e}"))?;
    Ok((out.width, out.height))
}

type PngReader = png::Reader<BufReader<File>>;

/// Opens a PNG, checks its header size ([`bounded`]) and decodes its first frame with
/// `transformations`: the reader (positioned after the frame), the pixel buffer and its layout.
fn read_png(
    path: &Path,
    transformations: png::Transformations,
) -> Result<(PngReader, Vec<u8>, png::OutputInfo), String> {
    let f = File::open(path).map_err(|e| e.to_string())?;
    let mut dec = png::Decoder::new(BufReader::with_capacity(1 << 16, f));
    dec.set_transformations(transformations);
    let mut reader = dec.read_info().map_err(|e| format!("not a PNG: {e}"))?;
    bounded(reader.info().width, reader.info().height)?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| "PNG too large".to_string())?;
    let mut buf = vec![0u8; size];
    let out = reader
        .next_frame(&mut buf)
        .map_err(|e| format!("corrupt PNG: {e}"))?;
    Ok((reader, buf, out))
}

/// Decodes a PNG file to a grayscale image: 8-bit gray stays 8-bit, 16-bit gray stays 16-bit,
/// colour is converted to 8-bit luma (ITU-R BT.601 weights), palette / low bit depths expanded.
pub(crate) fn decode_png(path: &Path) -> Result<GrayImage, String> {
    let (_, mut buf, out) = read_png(path, png::Transformations::EXPAND)?;
    buf.truncate(out.buffer_size());
    let (w, h) = (out.width, out.height);
    let n = w as usize * h as usize;
    let sixteen = out.bit_depth == png::BitDepth::Sixteen;
    let channels = out.color_type.samples();
    let pixels = match (channels, sixteen) {
        (1, false) => Pixels::U8(buf),
        (1, true) => Pixels::U16(
            buf.chunks_exact(2)
                .map(|c| u16::from_be_bytes([c[0], c[1]]))
                .collect(),
        ),
        (c, sixteen) => {
            // gray+alpha (2), rgb (3), rgba (4): luma of the first channel(s), alpha ignored
            let bps = if sixteen { 2 } else { 1 };
            let sample = |px: &[u8], k: usize| -> f32 {
                if sixteen {
                    u16::from_be_bytes([px[2 * k], px[2 * k + 1]]) as f32 / 257.0
                } else {
                    px[k] as f32
                }
            };
            let gray = buf
                .chunks_exact(c * bps)
                .map(|px| {
                    if c >= 3 {
                        luma(sample(px, 0), sample(px, 1), sample(px, 2))
                    } else {
                        sample(px, 0).round() as u8
                    }
                })
                .collect();
            Pixels::U8(gray)
        }
    };
    let len = match &pixels {
        Pixels::U8(d) => d.len(),
        Pixels::U16(d) => d.len(),
    };
    if len != n {
        return Err(format!("decoded {len} pixels, header says {w}x{h}"));
    }
    Ok(GrayImage {
        width: w,
        height: h,
        pixels,
    })
}

/// BT.601 luma of 8-bit-scaled channels, rounded.
fn luma(r: f32, g: f32, b: f32) -> u8 {
    (0.299 * r + 0.587 * g + 0.114 * b)
        .round()
        .clamp(0.0, 255.0) as u8
}

/// Converts a raw ROS image buffer (`sensor_msgs/Image` fields) to grayscale.
/// Rejects buffers shorter than `step * height` and steps shorter than a row.
pub(crate) fn raw_to_gray(
    width: u32,
    height: u32,
    encoding: &str,
    big_endian: bool,
    step: u32,
    data: &[u8],
) -> Result<GrayImage, String> {
    let bpp = match encoding {
        "mono8" | "8UC1" => 1,
        "mono16" | "16UC1" => 2,
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        other => {
            return Err(format!(
                "image encoding '{other}' is not supported (mono8, mono16, rgb8, bgr8, rgba8, bgra8)"
            ));
        }
    };
    if width == 0 || height == 0 {
        return Err(format!("empty image {width}x{height}"));
    }
    let row = width as u64 * bpp as u64;
    if (step as u64) < row {
        return Err(format!(
            "step {step} is shorter than a row ({width} px x {bpp} B = {row} B)"
        ));
    }
    let need = step as u64 * height as u64;
    if (data.len() as u64) < need {
        return Err(format!(
            "image data has {} bytes, but step x height = {step} x {height} = {need} bytes",
            data.len()
        ));
    }
    let (w, h, step) = (width as usize, height as usize, step as usize);
    let rows = (0..h).map(|y| &data[y * step..y * step + w * bpp]);
    let pixels = match bpp {
        1 => Pixels::U8(rows.flatten().copied().collect()),
        2 => Pixels::U16(
            rows.flat_map(|r| r.chunks_exact(2))
                .map(|c| {
                    if big_endian {
                        u16::from_be_bytes([c[0], c[1]])
                    } else {
                        u16::from_le_bytes([c[0], c[1]])
                    }
                })
                .collect(),
        ),
        _ => {
            let (ri, bi) = if encoding.starts_with("bgr") {
                (2, 0)
            } else {
                (0, 2)
            };
            Pixels::U8(
                rows.flat_map(|r| r.chunks_exact(bpp))
                    .map(|px| luma(px[ri] as f32, px[1] as f32, px[bi] as f32))
                    .collect(),
            )
        }
    };
    Ok(GrayImage {
        width,
        height,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huge_header_sizes_are_refused_before_decoding() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("huge.png");
        let f = File::create(&p).unwrap();
        let mut enc = png::Encoder::new(f, 100_000, 20);
        enc.set_color(png::ColorType::Grayscale);
        // a header and a bit of image data (far too little)
        let mut w = enc.write_header().unwrap();
        w.write_chunk(png::chunk::IDAT, &[0x78, 0x01, 0, 0, 0])
            .unwrap();
        drop(w);
        for e in [
            png_size(&p).unwrap_err(),
            decode_png(&p).unwrap_err(),
            check_png(&p).unwrap_err(),
        ] {
            assert!(e.contains("100000x20 px, more than 16384"), "{e}");
        }
    }

    #[test]
    fn raw_conversions() {
        let g = raw_to_gray(2, 1, "mono8", false, 3, &[10, 20, 99]).unwrap();
        assert_eq!(g.pixels, Pixels::U8(vec![10, 20]));
        let g = raw_to_gray(1, 1, "mono16", false, 2, &[0x34, 0x12]).unwrap();
        assert_eq!(g.pixels, Pixels::U16(vec![0x1234]));
        let g = raw_to_gray(1, 1, "mono16", true, 2, &[0x12, 0x34]).unwrap();
        assert_eq!(g.pixels, Pixels::U16(vec![0x1234]));
        // pure red in rgb8 and bgr8 gives the same luma 0.299 * 255 = 76.2
        let r = raw_to_gray(1, 1, "rgb8", false, 3, &[255, 0, 0]).unwrap();
        let b = raw_to_gray(1, 1, "bgr8", false, 3, &[0, 0, 255]).unwrap();
        assert_eq!(r.pixels, Pixels::U8(vec![76]));
        assert_eq!(b.pixels, r.pixels);
        let e = raw_to_gray(640, 480, "rgb8", false, 1920, &[0; 30]).unwrap_err();
        assert!(e.contains("30 bytes") && e.contains("921600"), "{e}");
        let e = raw_to_gray(4, 1, "mono8", false, 2, &[0; 8]).unwrap_err();
        assert!(e.contains("shorter than a row"), "{e}");
        let e = raw_to_gray(1, 1, "yuv422", false, 2, &[0; 8]).unwrap_err();
        assert!(e.contains("yuv422"), "{e}");
    }
}
