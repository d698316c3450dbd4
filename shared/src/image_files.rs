//! Which files the project reads as images: the camera's folder source and the evaluation's data sets take a
//! file by its name's ending, so both must agree with each other and with the decoders the workspace enables
//! (the `image` crate's features in the top-level `Cargo.toml`).

use std::path::Path;

/// File name endings read as images, lower case (compared case-insensitively).
pub const EXTENSIONS: [&str; 13] = [
    "png", "jpg", "jpeg", "bmp", "gif", "tif", "tiff", "webp", "ppm", "pgm", "pbm", "pnm", "tga",
];

/// Whether `path`'s name ends in one of [`EXTENSIONS`].
pub fn is_image_file(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endings_are_compared_without_case() {
        assert!(is_image_file(Path::new("a/obj1__0.PNG")));
        assert!(is_image_file(Path::new("scan.TiF")));
        assert!(is_image_file(Path::new("x.ppm")));
        assert!(!is_image_file(Path::new("README")));
        assert!(!is_image_file(Path::new("labels.txt")));
        assert!(!is_image_file(Path::new("png")));
    }
}
