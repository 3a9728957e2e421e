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
//! fixture of tests/it/preprocess_parity.rs and on the samples/ frames; the zune-jpeg decoder of
//! the `image` crate, used before, was off by up to 4-9 levels of 255 after the resize.
//!
//! **Layout.** One step a file: `decode.rs` (step 1), `bucket.rs` (steps 2-4) over
//! `resample.rs`, `normalise.rs` (step 5); this file holds the sizes and the loaders. The resampler and the
//! orientation walk are hand-written on purpose (their module docs say why).

mod bucket;
mod decode;
mod normalise;
mod resample;

use std::path::Path;

use ndarray::Array3;
use rayon::prelude::*;

use crate::error::{Error, Result};
use decode::image_error;

pub use bucket::{bucket_for_resized, resize_crop, resized_size, target_for};
pub use decode::{PIXEL_LIMIT, decode_rgb};
pub use normalise::{MEAN, STD, normalise};
pub use resample::{Filter, resample};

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

/// Where the model's pixels come from (sizes after EXIF orientation; the crop box may start at
/// a negative offset: black padding). The model image's own size is `rgb`'s.
pub use crate::engine::frame::CropGeometry;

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
    from_rgb(&decode_rgb(bytes, name)?, name, size, target)
}

/// Steps 2-5 on a decoded upright image (a video frame, say); `name` is used in errors only.
pub fn from_rgb(
    img: &image::RgbImage,
    name: &Path,
    size: Size,
    target: Option<(usize, usize)>,
) -> Result<Preprocessed> {
    let (rgb, geometry) =
        resize_crop(img, size, target).map_err(|reason| image_error(name, reason))?;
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

#[cfg(test)]
mod tests {
    use super::bucket::*;
    use super::decode::*;
    use super::resample::*;
    use super::*;
    use image::ImageFormat;
    use std::io::Cursor;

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
    /// fixtures (`normalise_f32_bits`, tests/it/preprocess_parity.rs).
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
