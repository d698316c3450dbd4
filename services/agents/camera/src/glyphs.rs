//! Digits as 3×5 block glyphs, for stamping the frame number and time into synthetic frames so a viewer (or a
//! test reading the pixels) can tell frames apart.

/// Rows of each glyph, top first; bit 2 is the left column. Index 0–9 are the digits, 10 is a blank.
const GLYPHS: [[u8; 5]; 11] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
    [0; 5],
];

/// Width of one character cell in glyph pixels (3 columns and a gap).
pub const CELL_W: u32 = 4;
/// Height of one text line in glyph pixels (5 rows and a gap).
pub const CELL_H: u32 = 6;

/// Draws the decimal digits of `text` (other characters are blanks) at `(x, y)` with glyph pixels `scale`
/// frame pixels wide, white on a black box, clipped to the `width × height` RGB frame `out`.
pub fn draw_text(out: &mut [u8], width: u32, height: u32, x: u32, y: u32, scale: u32, text: &str) {
    let scale = scale.max(1);
    let chars = text.chars().count() as u32;
    // Black box behind the text, one glyph pixel of margin around it.
    let box_w = (chars * CELL_W + 1) * scale;
    let box_h = (CELL_H + 1) * scale;
    fill_rect(out, width, height, x, y, box_w, box_h, [0, 0, 0]);
    for (i, c) in text.chars().enumerate() {
        let glyph = &GLYPHS[c.to_digit(10).map_or(10, |d| d as usize)];
        let cx = x + (1 + i as u32 * CELL_W) * scale;
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..3u32 {
                if bits & (0b100 >> col) != 0 {
                    let px = cx + col * scale;
                    let py = y + (1 + row as u32) * scale;
                    fill_rect(out, width, height, px, py, scale, scale, [255, 255, 255]);
                }
            }
        }
    }
}

/// Fills a rectangle, clipped to the frame.
#[allow(clippy::too_many_arguments)]
fn fill_rect(
    out: &mut [u8],
    width: u32,
    height: u32,
    x: u32,
    y: u32,
    w: u32,
    h: u32,
    rgb: [u8; 3],
) {
    let x1 = x.saturating_add(w).min(width);
    let y1 = y.saturating_add(h).min(height);
    if x >= x1 || y >= y1 {
        return;
    }
    let stride = width as usize * 3;
    for row in y..y1 {
        let start = row as usize * stride + x as usize * 3;
        let end = row as usize * stride + x1 as usize * 3;
        for px in out[start..end].chunks_exact_mut(3) {
            px.copy_from_slice(&rgb);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digits_are_drawn_and_clipped() {
        let (w, h) = (40u32, 10u32);
        let mut out = vec![7u8; (w * h * 3) as usize];
        draw_text(&mut out, w, h, 0, 0, 1, "18");
        // The box is black, the glyphs white; untouched pixels keep their value.
        assert_eq!(&out[0..3], &[0, 0, 0]);
        let at = |x: u32, y: u32| out[((y * w + x) * 3) as usize];
        assert_eq!(at(2, 1), 255, "top of the 1");
        assert_eq!(at(1, 1), 0);
        assert_eq!(at(39, 9), 7);
        // Far outside or partly outside the frame: no panic.
        draw_text(&mut out, w, h, 35, 8, 3, "123456");
        draw_text(&mut out, w, h, 100, 100, 1, "1");
    }
}
