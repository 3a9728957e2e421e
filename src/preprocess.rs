//! Image preprocessing: upstream `load_images_for_eval(size=512, crop=True)`, Pillow-exact.
//!
//! Per image, the same steps as the Python reference `wint3r_export.preprocess`:
//!
//! 1. Decode (PNG or JPEG only), apply the EXIF orientation (JPEG APP1 or PNG `eXIf`) and convert
//!    to RGB8 the way Pillow's `convert("RGB")` does: alpha is dropped (not composited), palettes
//!    are expanded, 16-bit RGB / RGBA / gray+alpha keep the high byte, and 16-bit grayscale is
//!    *clipped* to 255 (Pillow's `I;16` → `RGB`), so such images come out nearly white. JPEG
//!    files go through libjpeg-turbo's own decoder (the `mozjpeg` crate: the mozjpeg fork of
//!    libjpeg-turbo, built from its C source, no SIMD) with the settings Pillow uses, libjpeg's
//!    defaults (ISLOW integer IDCT, fancy upsampling, block smoothing), so the decoded pixels are
//!    Pillow's: 1 component is gray, 3 are RGB (YCbCr or RGB as the JFIF / Adobe markers say), 4
//!    are Adobe-inverted CMYK turned into RGB by Pillow's formula. Arithmetic-coded files are
//!    read; 12-bit and lossless ones are refused (Pillow refuses 12-bit ones too). The JPEG
//!    orientation follows Pillow's `getexif`: the Exif APP1 segments concatenated (the first
//!    one's IFD0 decides), and only without an orientation tag there, the XMP `tiff:Orientation`.
//! 2. Resize so that the long edge `S = max(w, h)` becomes [`LONG_EDGE`]: each side becomes
//!    `round(x * 512 / S)` (ties to even, as Python's `round`), with Lanczos when `S > 512`, else
//!    bicubic (upsampling too; no resize when the size is unchanged). [`resample`] reproduces
//!    Pillow 13's `ImagingResample` bit for bit (separable passes through an 8-bit intermediate,
//!    22-bit fixed-point coefficients, Pillow's choice of which pass runs first).
//! 3. Choose the target `(W, H)` among [`BUCKETS`] from the aspect of the resized image (see
//!    [`bucket_for_resized`]); portrait images use the transposed bucket, square ones are landscape.
//! 4. Centre crop the box `(cx - W/2, cy - H/2)` of size `W × H`, `cx, cy = w/2, h/2` (integer
//!    halves) of the resized image; where the box leaves the image the pixels are black (Pillow's
//!    `crop`), which happens for aspects beyond 2.2857 (e.g. 1242×375 → 512×155 → 512×224).
//! 5. Normalise: `(u8 as f32 / 255 - MEAN) / STD` in f32, channel-first (torchvision's `ToTensor`
//!    and `Normalize`, bit-exact).
//!
//! **Lower resolutions** ([`Size`], `wint3r reconstruct --size`): the long edge may be set
//! below upstream's 512, for speed. Step 2 then resizes to that long edge (Lanczos above it,
//! bicubic below), and step 3 uses upstream's buckets scaled to it, each height rounded down to
//! a multiple of the patch size ([`Size::buckets`]). At 512 everything is upstream's.
//! The checkpoint was trained at 512; what a lower size costs in accuracy is not known here.
//!
//! **Sequences.** All frames of a sequence share one resolution: the target of the FIRST frame
//! ([`load_sequence`], or pass `Some(target)` to [`load`]). A later frame is still resized by its
//! own long-edge-512 rule and then centre-cropped / black-padded to that target, even when its
//! own bucket differs: a portrait 384×512 frame in a 512×384 sequence keeps rows 64..448 and gets
//! 64 black columns on each side. Upstream picks a bucket per frame; the model needs one size.
//!
//! **Limits and errors.** Images above [`PIXEL_LIMIT`] pixels are refused from the header
//! dimensions, before any pixel is decoded (a decompression-bomb guard; Pillow's own guard is
//! 2 × 89.5 Mpx). Tiny images are accepted, as upstream (a 1×1 image becomes a flat 512×384
//! frame); only images so elongated (beyond 1024:1) that a side would round to 0 pixels are
//! refused, where upstream fails inside Pillow. Empty, truncated, corrupt, non-image and
//! unsupported files give [`Error::Image`] naming the file and the problem; nothing panics
//! (libjpeg's fatal errors unwind out of the C decoder and are caught here). A JPEG must reach
//! its end-of-image marker (Pillow refuses truncated files; libjpeg would fill them in); damage
//! inside the entropy-coded data is only a libjpeg warning, ignored as Pillow ignores it.
//!
//! **Exactness.** PNG and JPEG input give exactly Pillow 13's bytes (libjpeg-turbo 3.2 inside
//! it): the decoded RGB, and so the resized, cropped and normalised result. Checked on every
//! fixture of tests/preprocess_parity.rs and on the samples/ frames; the zune-jpeg decoder of
//! the `image` crate, used before, was off by up to 4-9 levels of 255 after the resize.
//!
//! **Hand-written on purpose.** The resampler stays ours: no crate reproduces Pillow's
//! fixed-point passes bit for bit (`fixtures_match_pillow` in tests/preprocess_parity.rs pins
//! it). So does the EXIF/XMP orientation walk: it follows Pillow's `getexif` choice of segment
//! and tag, which EXIF crates do not (the `exif_o*` fixtures of the same test pin it).

use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageDecoder, ImageFormat, ImageReader, Limits};
use ndarray::{Array3, ArrayView3};
use rayon::prelude::*;

use crate::error::{Error, Result};

/// Long edge of every resized image, upstream's (the default [`Size`]).
pub const LONG_EDGE: usize = 512;
/// Upstream's landscape target sizes `(W, H)`, in the order they are tried.
pub const BUCKETS: [(usize, usize); 5] =
    [(512, 384), (512, 336), (512, 288), (512, 256), (512, 224)];
/// Model sizes are multiples of the patch size (16 in every config).
pub const PATCH: usize = 16;

/// The long edge frames are resized to: upstream's 512 by default, or lower for speed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Size(usize);

impl Default for Size {
    fn default() -> Size {
        Size(LONG_EDGE)
    }
}

impl std::fmt::Display for Size {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl Size {
    /// Smallest accepted long edge: 4 patches (a 64×48 frame).
    pub const MIN: usize = 4 * PATCH;

    /// A long edge of `px` pixels: a multiple of 16 from [`Size::MIN`] to 512. Above 512 the model
    /// would see more tokens than it was trained on and run slower, so it is refused.
    pub fn new(px: usize) -> Result<Size> {
        if !px.is_multiple_of(PATCH) || !(Size::MIN..=LONG_EDGE).contains(&px) {
            return Err(Error::Invalid(format!(
                "long edge {px} px: must be a multiple of {PATCH} from {} to {LONG_EDGE}",
                Size::MIN
            )));
        }
        Ok(Size(px))
    }

    pub fn long_edge(self) -> usize {
        self.0
    }

    /// Landscape targets `(W, H)` in the order they are tried: upstream's [`BUCKETS`] scaled to
    /// this long edge, heights rounded down to a multiple of 16, so that each bucket is at least
    /// as wide for its height as upstream's and an image of upstream's aspects loses no columns;
    /// at 512 exactly [`BUCKETS`].
    pub fn buckets(self) -> [(usize, usize); 5] {
        BUCKETS.map(|(bw, bh)| (self.0, (self.0 * bh / (bw * PATCH)).max(1) * PATCH))
    }
}
/// ImageNet channel means (RGB), as torchvision gets them: f64 values rounded to f32.
pub const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (RGB).
pub const STD: [f32; 3] = [0.229, 0.224, 0.225];
/// Largest accepted image, in pixels (width × height from the header).
pub const PIXEL_LIMIT: u64 = 100_000_000;

/// Where the model's pixels come from (sizes after EXIF orientation; the crop box may start at
/// a negative offset: black padding). The model image's own size is `rgb`'s.
pub use crate::frame::CropGeometry;

/// One preprocessed frame.
#[derive(Clone, Debug)]
pub struct Preprocessed {
    /// Normalised model input (3, H, W).
    pub tensor: Array3<f32>,
    /// The cropped RGB image (H, W, 3) that the tensor was made from.
    pub rgb: Array3<u8>,
    pub geometry: CropGeometry,
}

impl Preprocessed {
    /// The model image's (W, H): the sequence's target once this is its first frame.
    pub fn target(&self) -> (usize, usize) {
        let (h, w, _) = self.rgb.dim();
        (w, h)
    }
}

/// Size of a (w, h) image after the long-edge resize; `None` when a side would be 0 pixels.
pub fn resized_size(w: usize, h: usize, size: Size) -> Option<(usize, usize)> {
    let s = w.max(h);
    if s == 0 {
        return None;
    }
    // Python: int(round(x * 512 / S)); x * 512 is exact in f64, the division is correctly rounded.
    let side = |x: usize| ((x * size.0) as f64 / s as f64).round_ties_even() as usize;
    let (rw, rh) = (side(w), side(h));
    (rw > 0 && rh > 0).then_some((rw, rh))
}

/// Target (W, H) of a resized image: the first bucket whose ratio exceeds `long / short - 0.001`,
/// else the last (512×224 at 512); transposed for portrait images.
pub fn bucket_for_resized(rw: usize, rh: usize, size: Size) -> (usize, usize) {
    let portrait = rh > rw;
    let aspect = if portrait {
        rh as f64 / rw as f64
    } else {
        rw as f64 / rh as f64
    };
    let buckets = size.buckets();
    let (bw, bh) = buckets
        .iter()
        .copied()
        .find(|&(bw, bh)| bw as f64 / bh as f64 > aspect - 0.001)
        .unwrap_or(buckets[buckets.len() - 1]);
    if portrait { (bh, bw) } else { (bw, bh) }
}

/// Target (W, H) of an image of size (w, h) after EXIF orientation. Images too elongated to be
/// resized (see [`resized_size`]) get the widest bucket, the one their aspect would choose.
pub fn target_for(w: usize, h: usize, size: Size) -> (usize, usize) {
    match resized_size(w, h, size) {
        Some((rw, rh)) => bucket_for_resized(rw, rh, size),
        None if h > w => bucket_for_resized(1, size.0, size),
        None => bucket_for_resized(size.0, 1, size),
    }
}

/// Reads and preprocesses one image file; `target` (W, H) overrides the image's own bucket.
pub fn load(path: &Path, size: Size, target: Option<(usize, usize)>) -> Result<Preprocessed> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    from_bytes(&bytes, path, size, target)
}

/// Preprocesses an encoded image held in memory; `name` is used in error messages only.
pub fn from_bytes(
    bytes: &[u8],
    name: &Path,
    size: Size,
    target: Option<(usize, usize)>,
) -> Result<Preprocessed> {
    let img = decode_rgb(bytes, name)?;
    let (rgb, geometry) =
        resize_crop(&img, size, target).map_err(|reason| image_error(name, reason))?;
    Ok(Preprocessed {
        tensor: normalise(rgb.view()),
        rgb,
        geometry,
    })
}

/// Loads a sequence at the target of its first frame (see the module docs); frames after the
/// first are decoded in parallel, and the result keeps the input order.
pub fn load_sequence<P: AsRef<Path> + Sync>(paths: &[P], size: Size) -> Result<Vec<Preprocessed>> {
    let Some(first) = paths.first() else {
        return Err(Error::Invalid("load_sequence: no images".into()));
    };
    let first = load(first.as_ref(), size, None)?;
    let target = Some(first.target());
    let rest = paths[1..]
        .par_iter()
        .map(|p| load(p.as_ref(), size, target))
        .collect::<Result<Vec<_>>>()?;
    Ok(std::iter::once(first).chain(rest).collect())
}

/// Step 5: (H, W, 3) u8 → (3, H, W) f32, `(v / 255 - mean) / std` with f32 operations in
/// torchvision's order, so the result is bit-identical to `Normalize(ToTensor(img))`.
pub fn normalise(rgb: ArrayView3<u8>) -> Array3<f32> {
    let (h, w, _) = rgb.dim();
    Array3::from_shape_fn((3, h, w), |(c, y, x)| {
        (rgb[[y, x, c]] as f32 / 255.0 - MEAN[c]) / STD[c]
    })
}

fn image_error(name: &Path, reason: impl Into<String>) -> Error {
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

fn check_pixels(w: u32, h: u32, kind: &str) -> std::result::Result<(), String> {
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
fn decode_png(bytes: &[u8]) -> std::result::Result<image::RgbImage, String> {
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
fn decode_jpeg(bytes: &[u8]) -> std::result::Result<image::RgbImage, String> {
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

fn decode_jpeg_unwinding(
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
fn jpeg_orientation<'a>(app1: impl Iterator<Item = &'a [u8]>) -> image::metadata::Orientation {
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
fn exif_orientation_tag(tiff: &[u8]) -> Option<u16> {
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
fn xmp_orientation(xmp: &[u8]) -> Option<u8> {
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
fn cmyk_to_rgb(p: &[u8]) -> [u8; 3] {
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
fn jpeg_reaches_eoi(b: &[u8]) -> bool {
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
fn png_is_gray16(bytes: &[u8]) -> bool {
    // Signature (8), chunk length (4), "IHDR" (4), width (4), height (4), bit depth, colour type.
    bytes.len() > 25 && &bytes[12..16] == b"IHDR" && bytes[24] == 16 && bytes[25] == 0
}

/// Pillow's `convert("RGB")` on what Pillow would have opened.
fn to_rgb8_like_pillow(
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

/// Steps 2-4 on an RGB8 image: the (H, W, 3) model image and its geometry. `target` (W, H) must
/// be even and non-zero; `None` takes the image's own bucket.
pub fn resize_crop(
    img: &image::RgbImage,
    size: Size,
    target: Option<(usize, usize)>,
) -> std::result::Result<(Array3<u8>, CropGeometry), String> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (rw, rh) = resized_size(w, h, size).ok_or_else(|| {
        format!(
            "a {w}x{h} image is too elongated: resizing its long edge to {} leaves a side of 0 pixels",
            size.0
        )
    })?;
    let (tw, th) = target.unwrap_or_else(|| bucket_for_resized(rw, rh, size));
    if tw == 0 || th == 0 || tw % 2 == 1 || th % 2 == 1 {
        return Err(format!("target size {tw}x{th} must be even and non-zero"));
    }
    let filter = if w.max(h) > size.0 {
        Filter::Lanczos
    } else {
        Filter::Bicubic
    };
    let resized = resample(img.as_raw(), w, h, rw, rh, filter);
    let (x0, y0) = (
        (rw / 2) as i64 - (tw / 2) as i64,
        (rh / 2) as i64 - (th / 2) as i64,
    );
    let rgb = crop_or_pad(&resized, rw, rh, x0, y0, tw, th);
    // Sizes fit u32 (decoded images are bounded by PIXEL_LIMIT), offsets i32.
    let geometry = CropGeometry {
        orig_w: w as u32,
        orig_h: h as u32,
        resized_w: rw as u32,
        resized_h: rh as u32,
        crop_x: x0 as i32,
        crop_y: y0 as i32,
    };
    Ok((rgb, geometry))
}

/// The `tw × th` window at (x0, y0) of a packed RGB8 image, black outside it (Pillow's `crop`).
fn crop_or_pad(
    src: &[u8],
    w: usize,
    h: usize,
    x0: i64,
    y0: i64,
    tw: usize,
    th: usize,
) -> Array3<u8> {
    let mut out = Array3::<u8>::zeros((th, tw, 3));
    // Columns of the window that fall inside the source.
    let xs = x0.max(0)..(x0 + tw as i64).min(w as i64);
    if xs.is_empty() {
        return out;
    }
    let dst = out.as_slice_mut().expect("fresh array is contiguous");
    for ty in 0..th {
        let sy = y0 + ty as i64;
        if sy < 0 || sy >= h as i64 {
            continue;
        }
        let (a, b) = (xs.start as usize, xs.end as usize);
        let s = (sy as usize * w + a) * 3;
        let d = (ty * tw + (xs.start - x0) as usize) * 3;
        dst[d..d + (b - a) * 3].copy_from_slice(&src[s..s + (b - a) * 3]);
    }
    out
}

/// The two Pillow filters that upstream uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Filter {
    Bicubic,
    Lanczos,
}

impl Filter {
    fn support(self) -> f64 {
        match self {
            Filter::Bicubic => 2.0,
            Filter::Lanczos => 3.0,
        }
    }

    // The kernels are written as in Pillow (same operations, same order) so that the f64
    // coefficients, and thus their fixed-point roundings, are identical.
    fn eval(self, x: f64) -> f64 {
        match self {
            Filter::Bicubic => {
                const A: f64 = -0.5;
                let x = x.abs();
                if x < 1.0 {
                    ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
                } else if x < 2.0 {
                    (((x - 5.0) * x + 8.0) * x - 4.0) * A
                } else {
                    0.0
                }
            }
            Filter::Lanczos => {
                if (-3.0..3.0).contains(&x) {
                    sinc(x) * sinc(x / 3.0)
                } else {
                    0.0
                }
            }
        }
    }
}

fn sinc(x: f64) -> f64 {
    if x == 0.0 {
        return 1.0;
    }
    let x = x * std::f64::consts::PI;
    x.sin() / x
}

/// Fractional bits of the fixed-point coefficients: 32 bits less 8 for the pixel value and 2 for
/// the overshoot of filters with negative lobes.
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Per output pixel: first input index, the coefficients (fixed point) for the inputs from there.
struct Coeffs {
    bounds: Vec<(usize, usize)>,
    ksize: usize,
    kk: Vec<i32>,
}

/// Pillow's `precompute_coeffs` + `normalize_coeffs_8bpc` for the full input range.
fn precompute_coeffs(in_size: usize, out_size: usize, filter: Filter) -> Coeffs {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = filter.support() * filterscale;
    let ksize = support.ceil() as usize * 2 + 1;
    let inv_filterscale = 1.0 / filterscale;
    let mut bounds = Vec::with_capacity(out_size);
    let mut kk = vec![0i32; out_size * ksize];
    let mut k = vec![0f64; ksize];
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        // C's (int) cast truncates toward zero; negative starts are clamped to 0 anyway.
        let xmin = ((center - support + 0.5) as i64).max(0);
        let xmax = ((center + support + 0.5) as i64).min(in_size as i64) - xmin;
        let n = xmax.max(0) as usize;
        let mut ww = 0.0;
        for (x, kx) in k.iter_mut().enumerate().take(n) {
            let w = filter.eval(((x as i64 + xmin) as f64 - center + 0.5) * inv_filterscale);
            *kx = w;
            ww += w;
        }
        let row = &mut kk[xx * ksize..xx * ksize + n];
        for (dst, &kx) in row.iter_mut().zip(&k[..n]) {
            let kx = if ww != 0.0 { kx / ww } else { kx };
            let scaled = kx * (1u32 << PRECISION_BITS) as f64;
            *dst = if kx < 0.0 {
                (-0.5 + scaled) as i32
            } else {
                (0.5 + scaled) as i32
            };
        }
        bounds.push((xmin as usize, n));
    }
    Coeffs { bounds, ksize, kk }
}

#[inline]
fn clip8(acc: i32) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

const HALF: i32 = 1 << (PRECISION_BITS - 1);

/// Pillow's `ImagingResample` (Pillow 13, the pinned reference) for a packed RGB8 image,
/// bit-exact. Two separable passes through an 8-bit intermediate; a pass whose size does not
/// change is skipped, and no change at all is a copy. The horizontal pass runs first (only over
/// the rows the vertical pass reads) unless the height shrinks by more than twice as many pixels
/// as the width, then the vertical pass runs first. Pillow ≤ 12 always ran horizontal first;
/// the order changes the 8-bit rounding of the intermediate, so it matters for exactness.
///
/// Panics if `src` is not `w * h * 3` bytes or an output side is 0.
pub fn resample(
    src: &[u8],
    w: usize,
    h: usize,
    out_w: usize,
    out_h: usize,
    filter: Filter,
) -> Vec<u8> {
    assert_eq!(src.len(), w * h * 3, "resample: buffer is not {w}x{h} RGB");
    assert!(
        out_w > 0 && out_h > 0,
        "resample: empty output {out_w}x{out_h}"
    );
    let (need_h, need_v) = (out_w != w, out_h != h);
    if !need_h && !need_v {
        return src.to_vec();
    }
    let (dw, dh) = (w as i64 - out_w as i64, h as i64 - out_h as i64);
    let horizontal_first = !(dh > 0 && dh > dw * 2);
    let horiz = need_h.then(|| precompute_coeffs(w, out_w, filter));
    let vert = precompute_coeffs(h, out_h, filter);
    if horizontal_first {
        let (rows, offset) = match &horiz {
            Some(horiz) => {
                // Only the source rows that the vertical pass reads.
                let first = vert.bounds[0].0;
                let (last, n) = vert.bounds[out_h - 1];
                (
                    horizontal_pass(src, w, first..last + n, out_w, horiz),
                    first,
                )
            }
            None => (src.to_vec(), 0),
        };
        if !need_v {
            return rows;
        }
        vertical_pass(&rows, out_w, offset, out_h, &vert)
    } else {
        let cols = vertical_pass(src, w, 0, out_h, &vert);
        match &horiz {
            Some(horiz) => horizontal_pass(&cols, w, 0..out_h, out_w, horiz),
            None => cols,
        }
    }
}

/// Horizontal pass over source rows `rows` of a packed RGB8 image of width `w`.
fn horizontal_pass(
    src: &[u8],
    w: usize,
    rows: std::ops::Range<usize>,
    out_w: usize,
    c: &Coeffs,
) -> Vec<u8> {
    let mut out = vec![0u8; rows.len() * out_w * 3];
    out.par_chunks_mut(out_w * 3)
        .enumerate()
        .for_each(|(r, line)| {
            let y = rows.start + r;
            let input = &src[y * w * 3..(y + 1) * w * 3];
            for (xx, px) in line.chunks_exact_mut(3).enumerate() {
                let (xmin, n) = c.bounds[xx];
                let k = &c.kk[xx * c.ksize..xx * c.ksize + n];
                let mut acc = [HALF; 3];
                for (p, &kx) in input[xmin * 3..(xmin + n) * 3].chunks_exact(3).zip(k) {
                    for ch in 0..3 {
                        acc[ch] = acc[ch].wrapping_add((p[ch] as i32).wrapping_mul(kx));
                    }
                }
                for ch in 0..3 {
                    px[ch] = clip8(acc[ch]);
                }
            }
        });
    out
}

/// Vertical pass of a packed RGB8 image of width `w` whose row 0 is source row `offset`.
fn vertical_pass(src: &[u8], w: usize, offset: usize, out_h: usize, c: &Coeffs) -> Vec<u8> {
    let stride = w * 3;
    let mut out = vec![0u8; out_h * stride];
    out.par_chunks_mut(stride)
        .enumerate()
        .for_each(|(yy, line)| {
            let (ymin, n) = c.bounds[yy];
            let k = &c.kk[yy * c.ksize..yy * c.ksize + n];
            let base = (ymin - offset) * stride;
            for (i, px) in line.iter_mut().enumerate() {
                let mut acc = HALF;
                for (j, &ky) in k.iter().enumerate() {
                    acc = acc.wrapping_add((src[base + j * stride + i] as i32).wrapping_mul(ky));
                }
                *px = clip8(acc);
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: Size = Size(LONG_EDGE);

    #[test]
    fn buckets_of_the_spec_examples() {
        let cases = [
            ((1920, 1080), (512, 288)),
            ((640, 480), (512, 384)),
            ((800, 600), (512, 384)),
            ((512, 512), (512, 384)),
            ((1000, 1000), (512, 384)),
            ((1024, 640), (512, 288)),
            ((300, 200), (512, 336)),
            ((2048, 1024), (512, 256)),
            ((1080, 1920), (288, 512)),
            ((1242, 375), (512, 224)),
            ((1, 1), (512, 384)),
        ];
        for ((w, h), want) in cases {
            assert_eq!(target_for(w, h, D), want, "{w}x{h}");
        }
        assert_eq!(resized_size(1242, 375, D), Some((512, 155)));
        assert_eq!(resized_size(300, 200, D), Some((512, 341)));
        assert_eq!(resized_size(1, 2000, D), None);
        assert_eq!(target_for(1, 2000, D), (224, 512));
    }

    #[test]
    fn sizes_scale_the_buckets() {
        assert_eq!(D.buckets(), BUCKETS);
        let s384 = Size::new(384).unwrap();
        assert_eq!(
            s384.buckets(),
            [(384, 288), (384, 240), (384, 208), (384, 192), (384, 160)]
        );
        // 4:3 keeps its whole frame; 16:9 (384×216) takes 384×208; portrait is transposed.
        assert_eq!(target_for(640, 480, s384), (384, 288));
        assert_eq!(target_for(1920, 1080, s384), (384, 208));
        assert_eq!(target_for(1080, 1920, s384), (208, 384));
        assert_eq!(resized_size(1920, 1080, s384), Some((384, 216)));
        let s64 = Size::new(Size::MIN).unwrap();
        assert_eq!(s64.buckets()[0], (64, 48));
        assert!(s64.buckets().iter().all(|&(_, h)| h >= PATCH));
        for bad in [0, 48, 100, 528, 1024] {
            let e = Size::new(bad).unwrap_err().to_string();
            assert!(e.contains(&bad.to_string()), "{e}");
        }
        // The resize filter follows the chosen long edge: 640 px shrinks with Lanczos to 384.
        let img = picture(640, 480);
        let (rgb, g) = resize_crop(&img, s384, None).unwrap();
        assert_eq!(
            (rgb.dim(), g.resized_w, g.resized_h),
            ((288, 384, 3), 384, 288)
        );
        let want = resample(img.as_raw(), 640, 480, 384, 288, Filter::Lanczos);
        assert_eq!(rgb.as_slice().unwrap(), &want[..]);
    }

    #[test]
    fn rounding_is_ties_to_even() {
        // 3 * 512 / 4 = 384 exactly; 1 * 512 / 1024 = 0.5 rounds to 0 (even), 3 * 512 / 1024 = 1.5 to 2.
        assert_eq!(resized_size(4, 3, D), Some((512, 384)));
        assert_eq!(resized_size(1024, 1, D), None);
        assert_eq!(resized_size(1024, 3, D), Some((512, 2)));
    }

    #[test]
    fn crop_pads_with_black() {
        let src: Vec<u8> = (0..4 * 2 * 3).map(|v| v as u8 + 1).collect();
        let out = crop_or_pad(&src, 4, 2, -1, -1, 6, 4);
        assert_eq!(out.dim(), (4, 6, 3));
        assert!(out.slice(ndarray::s![0, .., ..]).iter().all(|&v| v == 0));
        assert!(out.slice(ndarray::s![.., 0, ..]).iter().all(|&v| v == 0));
        assert_eq!(out[[1, 1, 0]], 1);
        assert_eq!(out[[2, 4, 2]], src[(4 + 3) * 3 + 2]);
    }

    fn encode(img: &image::RgbImage, format: ImageFormat) -> Vec<u8> {
        let mut out = Cursor::new(Vec::new());
        img.write_to(&mut out, format).expect("encode");
        out.into_inner()
    }

    fn reason(bytes: &[u8]) -> String {
        match from_bytes(bytes, Path::new("x.img"), D, None) {
            Err(Error::Image { path, reason }) => {
                assert_eq!(path, Path::new("x.img"));
                reason
            }
            Err(other) => panic!("wrong error kind: {other}"),
            Ok(p) => panic!("accepted: {:?}", p.geometry),
        }
    }

    fn picture(w: u32, h: u32) -> image::RgbImage {
        image::RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([(x * 7) as u8, (y * 5) as u8, ((x ^ y) * 3) as u8])
        })
    }

    /// A PNG made of its signature and an IHDR only: enough for the header check.
    fn png_header_only(w: u32, h: u32) -> Vec<u8> {
        let mut png = encode(&picture(8, 8), ImageFormat::Png);
        png[16..20].copy_from_slice(&w.to_be_bytes());
        png[20..24].copy_from_slice(&h.to_be_bytes());
        let crc = crc32fast::hash(&png[12..29]);
        png[29..33].copy_from_slice(&crc.to_be_bytes());
        png
    }

    #[test]
    fn bad_inputs_are_named_errors() {
        assert!(reason(b"").contains("empty file"));
        assert!(reason(b"hello, this is text and no image").contains("not a PNG or JPEG"));
        assert!(
            reason(b"GIF89a\x01\x00\x01\x00\x00\x00\x00;").contains("unsupported image format gif")
        );
        assert!(
            reason(b"BM\x00\x00\x00\x00\x00\x00\x00\x00").contains("unsupported image format bmp")
        );
        let png = encode(&picture(64, 48), ImageFormat::Png);
        for cut in [10, 30, png.len() / 2, png.len() - 13] {
            let r = reason(&png[..cut]);
            assert!(r.contains("PNG"), "cut at {cut}: {r}");
        }
        let jpg = encode(&picture(64, 48), ImageFormat::Jpeg);
        for cut in [
            2,
            4,
            100,
            jpg.len() / 2,
            jpg.len() - 20,
            jpg.len() - 2,
            jpg.len() - 1,
        ] {
            let r = reason(&jpg[..cut]);
            assert!(r.contains("JPEG"), "cut at {cut}: {r}");
        }
        // Bytes after the end-of-image marker are fine, as in Pillow.
        let mut trailing = jpg.clone();
        trailing.extend_from_slice(b"trailing bytes");
        assert!(from_bytes(&trailing, Path::new("t.jpg"), D, None).is_ok());
        assert!(from_bytes(&jpg, Path::new("t.jpg"), D, None).is_ok());
    }

    /// A baseline JPEG whose SOF0 segment `edit` changes (`sof[0]` is the precision, then height
    /// and width, big-endian).
    fn jpeg_with_sof(edit: impl Fn(&mut [u8])) -> Vec<u8> {
        let mut jpg = encode(&picture(64, 48), ImageFormat::Jpeg);
        let at = jpg
            .windows(2)
            .position(|w| w == [0xFF, 0xC0])
            .expect("SOF0");
        edit(&mut jpg[at + 4..at + 9]);
        jpg
    }

    #[test]
    fn jpeg_header_errors_are_named() {
        // 20000 x 20000: refused from the header, before libjpeg allocates anything.
        let r = reason(&jpeg_with_sof(|sof| {
            sof[1..5].copy_from_slice(&[0x4E, 0x20, 0x4E, 0x20]);
        }));
        assert!(r.contains("exceeds the limit of 100000000"), "{r}");
        // libjpeg's fatal error unwinds out of the C decoder and becomes a named error.
        let r = reason(&jpeg_with_sof(|sof| sof[0] = 12));
        assert!(
            r.starts_with("cannot read the JPEG header:") && r.contains("precision 12"),
            "{r}"
        );
        let r = reason(&jpeg_with_sof(|sof| sof[1..3].fill(0)));
        assert!(r.starts_with("cannot read the JPEG header:"), "{r}");
    }

    #[test]
    fn cmyk_converts_as_pillow() {
        // libjpeg's CMYK output → Pillow's "CMYK;I" + convert("RGB"), values from Pillow 13.
        let cases = [
            ([0, 0, 0, 0], [0, 0, 0]),
            ([255, 255, 255, 255], [255, 255, 255]),
            ([10, 200, 128, 77], [3, 60, 39]),
            ([255, 0, 30, 128], [128, 0, 15]),
            ([3, 250, 99, 254], [3, 249, 99]),
        ];
        for (cmyk, rgb) in cases {
            assert_eq!(cmyk_to_rgb(&cmyk), rgb, "{cmyk:?}");
        }
    }

    /// "Exif\0\0" + a little-endian TIFF block whose IFD0 holds `entries` (tag, type, count, value).
    fn exif_segment(entries: &[(u16, u16, u32, u16)]) -> Vec<u8> {
        let mut v = b"Exif\0\0II\x2a\0\x08\0\0\0".to_vec();
        v.extend_from_slice(&(entries.len() as u16).to_le_bytes());
        for &(tag, kind, count, value) in entries {
            v.extend_from_slice(&tag.to_le_bytes());
            v.extend_from_slice(&kind.to_le_bytes());
            v.extend_from_slice(&count.to_le_bytes());
            v.extend_from_slice(&u32::from(value).to_le_bytes());
        }
        v.extend_from_slice(&0u32.to_le_bytes());
        v
    }

    #[test]
    fn jpeg_orientation_follows_pillow() {
        use image::metadata::Orientation as O;
        let orient = |segments: &[&[u8]]| jpeg_orientation(segments.iter().copied());
        let six = exif_segment(&[(0x010F, 2, 1, 0), (0x0112, 3, 1, 6)]);
        let three = exif_segment(&[(0x0112, 3, 1, 3)]);
        let none = exif_segment(&[(0x010F, 2, 1, 0)]);
        let bad = exif_segment(&[(0x0112, 3, 1, 9)]);
        let xmp = b"http://ns.adobe.com/xap/1.0/\0<x tiff:Orientation=\"8\"/>".as_slice();
        let xmp_elem = b"http://ns.adobe.com/xap/1.0/\0<tiff:Orientation>5</tiff:Orientation>";
        assert_eq!(orient(&[]), O::NoTransforms);
        assert_eq!(orient(&[&six]), O::Rotate90);
        // The first Exif segment's IFD0 decides (Pillow appends later ones to it).
        assert_eq!(orient(&[&six, &three]), O::Rotate90);
        assert_eq!(orient(&[&three, &six]), O::Rotate180);
        // A doubled "Exif\0\0" header is stripped, as Pillow does.
        let doubled = [b"Exif\0\0".as_slice(), &six].concat();
        assert_eq!(orient(&[&doubled]), O::Rotate90);
        // XMP only when the Exif data has no orientation tag.
        assert_eq!(orient(&[xmp]), O::Rotate270);
        assert_eq!(orient(&[&none, xmp]), O::Rotate270);
        assert_eq!(orient(&[xmp_elem]), O::Rotate90FlipH);
        assert_eq!(orient(&[&three, xmp]), O::Rotate180);
        assert_eq!(orient(&[&bad, xmp]), O::NoTransforms);
        // Unreadable Exif data is no orientation, not an error.
        assert_eq!(orient(&[&six[..12]]), O::NoTransforms);
        assert_eq!(
            orient(&[b"Exif\0\0MM\0\x2a\xff\xff\xff\xff"]),
            O::NoTransforms
        );
    }

    #[test]
    fn pixel_limit_is_checked_from_the_header() {
        // 20000 x 20000 = 4e8 pixels: refused before any pixel data is looked at (there is none).
        let r = reason(&png_header_only(20_000, 20_000));
        assert!(r.contains("exceeds the limit of 100000000"), "{r}");
        // Within the limit, the same header-only file fails later, on its missing data.
        let r = reason(&png_header_only(100, 100));
        assert!(r.contains("PNG") && !r.contains("limit"), "{r}");
    }

    #[test]
    fn tiny_images_are_accepted_and_elongated_ones_refused() {
        let one = encode(
            &image::RgbImage::from_pixel(1, 1, image::Rgb([10, 20, 30])),
            ImageFormat::Png,
        );
        let p = from_bytes(&one, Path::new("one.png"), D, None).expect("1x1");
        assert_eq!(p.target(), (512, 384));
        assert!(
            p.rgb
                .outer_iter()
                .all(|row| row.outer_iter().all(|px| px.to_vec() == [10, 20, 30]))
        );
        let r = reason(&encode(&picture(1100, 1), ImageFormat::Png));
        assert!(r.contains("too elongated"), "{r}");
        let err = from_bytes(&one, Path::new("one.png"), D, Some((511, 384))).unwrap_err();
        assert!(err.to_string().contains("must be even"), "{err}");
    }

    /// Hand values of `(v / 255 - mean) / std` (exact decimal arithmetic) and the channel-first
    /// layout; the float32 bits are pinned to the Python reference by the preprocessing
    /// fixtures (`normalise_f32_bits`, tests/preprocess_parity.rs).
    #[test]
    fn normalise_against_hand_values() {
        let mut rgb = Array3::<u8>::zeros((2, 3, 3));
        rgb[[0, 0, 0]] = 0;
        rgb[[1, 2, 0]] = 255;
        rgb[[0, 1, 1]] = 128;
        rgb[[1, 0, 2]] = 51;
        let t = normalise(rgb.view());
        assert_eq!(t.dim(), (3, 2, 3));
        let hand = [
            ((0, 0, 0), -2.117_903_930_131_004_3),
            ((0, 1, 2), 2.248_908_296_943_231_5),
            ((1, 0, 1), 0.205_182_072_829_131_65),
            ((2, 1, 0), -0.915_555_555_555_555_6),
            ((2, 0, 0), -1.804_444_444_444_444_4),
        ];
        for ((c, y, x), want) in hand {
            let got = f64::from(t[[c, y, x]]);
            assert!(
                (got - want).abs() <= 8.0 * f64::from(f32::EPSILON) * 2.64,
                "{c} {y} {x}: {got}"
            );
        }
    }

    #[test]
    fn identity_resize_is_a_copy() {
        let src: Vec<u8> = (0..5 * 3 * 3).map(|v| (v * 7) as u8).collect();
        assert_eq!(resample(&src, 5, 3, 5, 3, Filter::Lanczos), src);
    }
}
