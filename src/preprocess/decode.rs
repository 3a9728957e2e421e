//! Step 1: decode PNG or JPEG, apply the EXIF orientation and convert to RGB8 exactly as Pillow
//! does (see the module docs of [`super`]). The EXIF/XMP orientation walk stays hand-written: it
//! follows Pillow's `getexif` choice of segment and tag, which EXIF crates do not (the `exif_o*`
//! fixtures of tests/it/preprocess_parity.rs pin it).

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageDecoder, ImageFormat, ImageReader, Limits};

use crate::error::{Error, Result};

/// Largest accepted image, in pixels (width × height from the header).
pub const PIXEL_LIMIT: u64 = 100_000_000;

pub(super) fn image_error(name: &Path, reason: impl Into<String>) -> Error {
    Error::Image {
        path: name.to_path_buf(),
        reason: reason.into(),
    }
}

/// Step 1: decode, orient and convert to RGB8 as Pillow does.
pub fn decode_rgb(bytes: &[u8], name: &Path) -> Result<image::RgbImage> {
    let fail = |reason: String| image_error(name, reason);
    if bytes.is_empty() {
        return Err(fail("empty file (0 bytes)".into()));
    }
    let format = image::guess_format(bytes)
        .map_err(|_| fail("not a PNG or JPEG image (unrecognised content)".into()))?;
    match format {
        ImageFormat::Png => decode_png(bytes).map_err(fail),
        // libjpeg would fill the missing part in; Pillow refuses such files.
        ImageFormat::Jpeg if !jpeg_reaches_eoi(bytes) => {
            Err(fail("truncated JPEG data: no end-of-image marker".into()))
        }
        ImageFormat::Jpeg => decode_jpeg(bytes).map_err(fail),
        other => Err(fail(format!(
            "unsupported image format {}: only PNG and JPEG are read",
            other.extensions_str().first().copied().unwrap_or("?")
        ))),
    }
}

pub(super) fn check_pixels(w: u32, h: u32, kind: &str) -> std::result::Result<(), String> {
    let pixels = u64::from(w) * u64::from(h);
    if pixels > PIXEL_LIMIT {
        return Err(format!(
            "{w}x{h} = {pixels} pixels exceeds the limit of {PIXEL_LIMIT} (decompression-bomb guard)"
        ));
    }
    if pixels == 0 {
        return Err(format!("{kind} header says {w}x{h}: no pixels"));
    }
    Ok(())
}

/// A PNG file through the `image` crate, oriented, and converted as Pillow does.
pub(super) fn decode_png(bytes: &[u8]) -> std::result::Result<image::RgbImage, String> {
    let mut reader = ImageReader::with_format(Cursor::new(bytes), ImageFormat::Png);
    // The decoder may allocate the largest accepted image at 16-bit RGBA, and no more.
    let mut limits = Limits::default();
    limits.max_alloc = Some(PIXEL_LIMIT * 8);
    reader.limits(limits);
    let mut decoder = reader
        .into_decoder()
        .map_err(|e| format!("cannot read the PNG header: {e}"))?;
    let (w, h) = decoder.dimensions();
    check_pixels(w, h, "PNG")?;
    let orientation = decoder
        .orientation()
        .map_err(|e| format!("cannot read the PNG metadata: {e}"))?;
    let mut img = DynamicImage::from_decoder(decoder)
        .map_err(|e| format!("truncated or corrupt PNG data: {e}"))?;
    img.apply_orientation(orientation);
    to_rgb8_like_pillow(img, png_is_gray16(bytes))
}

/// A JPEG file as Pillow 13 decodes it, oriented, as RGB8: libjpeg-turbo's decoder (the mozjpeg
/// fork, plain C) with the settings Pillow leaves at libjpeg's defaults (ISLOW integer IDCT,
/// fancy upsampling, block smoothing, colour space guessed from the JFIF / Adobe markers), the
/// output chosen by the number of components as Pillow does (1: gray, 3: RGB, 4: CMYK read as
/// Adobe-inverted), then Pillow's own CMYK → RGB formula and its orientation rule
/// ([`jpeg_orientation`]).
pub(super) fn decode_jpeg(bytes: &[u8]) -> std::result::Result<image::RgbImage, String> {
    // libjpeg stops on a fatal error by unwinding out of the decoder (mozjpeg's error manager,
    // which also silences warnings, as Pillow does); `stage` says what was being read. The
    // decompressor is dropped, and its memory freed, on the way out.
    let stage = std::cell::Cell::new("header");
    let decoded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        decode_jpeg_unwinding(bytes, &stage)
    }));
    decoded.unwrap_or_else(|payload| {
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("unknown libjpeg error");
        let message = message.trim_start_matches("libjpeg fatal error: ");
        Err(match stage.get() {
            "header" => format!("cannot read the JPEG header: {message}"),
            _ => format!("truncated or corrupt JPEG data: {message}"),
        })
    })
}

pub(super) fn decode_jpeg_unwinding(
    bytes: &[u8],
    stage: &std::cell::Cell<&'static str>,
) -> std::result::Result<image::RgbImage, String> {
    use mozjpeg::{ColorSpace, Decompress, Marker};
    // Reads the markers up to the first scan; nothing of the image is allocated yet.
    let dec = Decompress::with_markers(&[Marker::APP(1)])
        .from_mem(bytes)
        .map_err(|e| format!("cannot read the JPEG header: {e}"))?;
    let (w, h) = (dec.width() as u32, dec.height() as u32);
    check_pixels(w, h, "JPEG")?;
    let orientation = jpeg_orientation(dec.markers().map(|m| m.data));
    let components = dec.components().len();
    let out_space = match components {
        1 => ColorSpace::JCS_GRAYSCALE,
        3 => ColorSpace::JCS_RGB,
        4 => ColorSpace::JCS_CMYK,
        n => return Err(format!("cannot handle a {n}-component JPEG")),
    };
    stage.set("data");
    let corrupt = |e: std::io::Error| format!("truncated or corrupt JPEG data: {e}");
    let mut started = dec.to_colorspace(out_space).map_err(corrupt)?;
    let samples: Vec<u8> = started.read_scanlines().map_err(corrupt)?;
    started.finish().map_err(corrupt)?;
    let n = w as usize * h as usize;
    if samples.len() != n * components {
        return Err(format!(
            "truncated or corrupt JPEG data: {} of {} samples decoded",
            samples.len(),
            n * components
        ));
    }
    let rgb: Vec<u8> = match components {
        1 => samples.iter().flat_map(|&v| [v; 3]).collect(),
        3 => samples,
        _ => samples.chunks_exact(4).flat_map(cmyk_to_rgb).collect(),
    };
    let img = image::RgbImage::from_raw(w, h, rgb).expect("buffer is w * h * 3 bytes");
    let mut img = DynamicImage::ImageRgb8(img);
    img.apply_orientation(orientation);
    Ok(img.into_rgb8())
}

/// The orientation that Pillow's `ImageOps.exif_transpose` applies, from a JPEG's APP1 segments:
/// the Exif segments concatenated (the first one's TIFF block, later ones appended, as Pillow's
/// `info["exif"]`), tag 0x0112 of IFD0; only when that tag is absent, `tiff:Orientation` in the
/// last XMP segment (Pillow's `getexif` fallback). Values other than 1-8 mean no transform.
pub(super) fn jpeg_orientation<'a>(
    app1: impl Iterator<Item = &'a [u8]>,
) -> image::metadata::Orientation {
    const EXIF: &[u8] = b"Exif\0\0";
    const XMP: &[u8] = b"http://ns.adobe.com/xap/1.0/\0";
    let (mut exif, mut xmp) = (None::<Vec<u8>>, None);
    for data in app1 {
        if let Some(rest) = data.strip_prefix(EXIF) {
            match &mut exif {
                Some(e) => e.extend_from_slice(rest),
                None => exif = Some(data.to_vec()),
            }
        } else if let Some(rest) = data.strip_prefix(XMP) {
            xmp = Some(rest);
        }
    }
    let tag = exif.and_then(|e| {
        // Pillow strips the "Exif\0\0" header once or twice.
        let tiff = e.strip_prefix(EXIF).unwrap_or(&e);
        exif_orientation_tag(tiff.strip_prefix(EXIF).unwrap_or(tiff))
    });
    let value = tag.or_else(|| xmp.and_then(xmp_orientation).map(u16::from));
    value
        .and_then(|v| image::metadata::Orientation::from_exif(v.min(255) as u8))
        .unwrap_or(image::metadata::Orientation::NoTransforms)
}

/// Tag 0x0112 of IFD0 of a TIFF block: its value when one SHORT (what the `image` crate reads),
/// 0 (no transform) when present in another form, `None` when absent or unreadable.
pub(super) fn exif_orientation_tag(tiff: &[u8]) -> Option<u16> {
    let big = match tiff.get(..4)? {
        [0x49, 0x49, 42, 0] => false,
        [0x4D, 0x4D, 0, 42] => true,
        _ => return None,
    };
    let bytes = |i: usize, n: usize| tiff.get(i..i.checked_add(n)?);
    let u16_at = |i: usize| {
        let b: [u8; 2] = bytes(i, 2)?.try_into().ok()?;
        Some(if big {
            u16::from_be_bytes(b)
        } else {
            u16::from_le_bytes(b)
        })
    };
    let u32_at = |i: usize| {
        let b: [u8; 4] = bytes(i, 4)?.try_into().ok()?;
        Some(if big {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    };
    let ifd = usize::try_from(u32_at(4)?).ok()?;
    for k in 0..usize::from(u16_at(ifd)?) {
        let entry = ifd.checked_add(2 + 12 * k)?;
        if u16_at(entry)? == 0x0112 {
            let one_short = u16_at(entry + 2)? == 3 && u32_at(entry + 4)? == 1;
            return Some(if one_short { u16_at(entry + 8)? } else { 0 });
        }
    }
    None
}

/// Pillow's `re.search(rb'tiff:Orientation(="|>)([0-9])', xmp)`.
pub(super) fn xmp_orientation(xmp: &[u8]) -> Option<u8> {
    const KEY: &[u8] = b"tiff:Orientation";
    xmp.windows(KEY.len())
        .enumerate()
        .filter(|(_, w)| *w == KEY)
        .find_map(|(i, _)| match &xmp[i + KEY.len()..] {
            [b'=', b'"', d, ..] | [b'>', d, ..] if d.is_ascii_digit() => Some(d - b'0'),
            _ => None,
        })
}

/// One libjpeg CMYK pixel to RGB as Pillow does: its "CMYK;I" rawmode inverts the four values
/// (Adobe's convention, assumed for every 4-component JPEG), then `cmyk2rgb` gives
/// `nk - MULDIV255(c, nk)` with `nk = 255 - k`.
pub(super) fn cmyk_to_rgb(p: &[u8]) -> [u8; 3] {
    let nk = i32::from(p[3]);
    let muldiv255 = |a: i32, b: i32| {
        let t = a * b + 128;
        ((t >> 8) + t) >> 8
    };
    let ch = |v: u8| (nk - muldiv255(255 - i32::from(v), nk)).clamp(0, 255) as u8;
    [ch(p[0]), ch(p[1]), ch(p[2])]
}

/// Whether the JPEG marker structure reaches its end-of-image marker: segments are skipped by
/// their lengths and entropy-coded data up to the next real marker, so an EOI inside an EXIF
/// thumbnail does not count. Bytes after the EOI are allowed, as by libjpeg.
pub(super) fn jpeg_reaches_eoi(b: &[u8]) -> bool {
    if !b.starts_with(&[0xFF, 0xD8]) {
        return false;
    }
    let mut i = 2;
    loop {
        // libjpeg skips stray bytes and fill 0xFFs before a marker.
        while i < b.len() && b[i] != 0xFF {
            i += 1;
        }
        while i < b.len() && b[i] == 0xFF {
            i += 1;
        }
        let Some(&marker) = b.get(i) else {
            return false;
        };
        i += 1;
        match marker {
            0xD9 => return true,
            // Standalone markers: restart markers, TEM, and a stuffed 0x00 seen out of a scan.
            0xD0..=0xD7 | 0x01 | 0x00 => continue,
            _ => {}
        }
        let Some(len) = b
            .get(i..i + 2)
            .map(|l| usize::from(u16::from_be_bytes([l[0], l[1]])))
        else {
            return false;
        };
        if len < 2 || i + len > b.len() {
            return false;
        }
        i += len;
        if marker == 0xDA {
            // Entropy-coded data runs to the next 0xFF that is neither stuffing (FF 00), a restart
            // marker (FF D0-D7) nor a fill byte.
            loop {
                match (b.get(i), b.get(i + 1)) {
                    (Some(0xFF), Some(&next))
                        if next != 0x00 && next != 0xFF && !(0xD0..=0xD7).contains(&next) =>
                    {
                        break;
                    }
                    (Some(_), Some(_)) => i += 1,
                    _ => return false,
                }
            }
        }
    }
}

/// Whether a PNG's IHDR says 16-bit grayscale: with a tRNS chunk the decoder hands it over as
/// gray+alpha, but Pillow still opens it as `I;16` (clipped), unlike a true 16-bit gray+alpha.
pub(super) fn png_is_gray16(bytes: &[u8]) -> bool {
    // Signature (8), chunk length (4), "IHDR" (4), width (4), height (4), bit depth, colour type.
    bytes.len() > 25 && &bytes[12..16] == b"IHDR" && bytes[24] == 16 && bytes[25] == 0
}

/// Pillow's `convert("RGB")` on what Pillow would have opened.
pub(super) fn to_rgb8_like_pillow(
    img: DynamicImage,
    gray16: bool,
) -> std::result::Result<image::RgbImage, String> {
    let (w, h) = (img.width(), img.height());
    let gray = |f: &dyn Fn(u32, u32) -> u8| {
        image::RgbImage::from_fn(w, h, |x, y| image::Rgb([f(x, y); 3]))
    };
    // Pillow's 16-bit PNG rawmodes (RGB;16B, RGBA;16B, LA;16B) keep the most significant byte;
    // I;16 → RGB clips at 255 instead.
    let high = |v: u16| (v >> 8) as u8;
    let clip = |v: u16| v.min(255) as u8;
    Ok(match img {
        DynamicImage::ImageRgb8(im) => im,
        DynamicImage::ImageRgba8(im) => image::RgbImage::from_fn(w, h, |x, y| {
            let p = im.get_pixel(x, y).0;
            image::Rgb([p[0], p[1], p[2]])
        }),
        DynamicImage::ImageLuma8(im) => gray(&|x, y| im.get_pixel(x, y).0[0]),
        DynamicImage::ImageLumaA8(im) => gray(&|x, y| im.get_pixel(x, y).0[0]),
        DynamicImage::ImageLuma16(im) => gray(&|x, y| clip(im.get_pixel(x, y).0[0])),
        DynamicImage::ImageLumaA16(im) if gray16 => gray(&|x, y| clip(im.get_pixel(x, y).0[0])),
        DynamicImage::ImageLumaA16(im) => gray(&|x, y| high(im.get_pixel(x, y).0[0])),
        DynamicImage::ImageRgb16(im) => image::RgbImage::from_fn(w, h, |x, y| {
            let p = im.get_pixel(x, y).0;
            image::Rgb([high(p[0]), high(p[1]), high(p[2])])
        }),
        DynamicImage::ImageRgba16(im) => image::RgbImage::from_fn(w, h, |x, y| {
            let p = im.get_pixel(x, y).0;
            image::Rgb([high(p[0]), high(p[1]), high(p[2])])
        }),
        other => return Err(format!("unsupported pixel format {:?}", other.color())),
    })
}
