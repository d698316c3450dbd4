//! How long the viewer's JPEG encoding takes per frame, for the CPU figures in docs/benchmarks.md:
//! `cargo run --release -p viewer --example jpeg_cost`. Two 640×480 pictures bound real ones: smooth gradients
//! (like a plain scene) and per-pixel noise (the worst case for JPEG).

use std::time::Instant;

use viewer::encode::{encode_rgb, JpegOptions};

fn main() {
    let (w, h) = (640u32, 480u32);
    let smooth: Vec<u8> = (0..w * h)
        .flat_map(|i| {
            let (x, y) = (i % w, i / w);
            [
                (x * 255 / w) as u8,
                (y * 255 / h) as u8,
                ((x + y) % 256) as u8,
            ]
        })
        .collect();
    let mut state = 0x2545_f491_u32;
    let noisy: Vec<u8> = (0..w * h * 3)
        .map(|_| {
            // xorshift: a fixed, dependency-free noise picture.
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state >> 24) as u8
        })
        .collect();
    println!("| picture | quality | ms/frame | bytes |");
    println!("|---|---|---|---|");
    for (name, px) in [("smooth 640×480", &smooth), ("noise 640×480", &noisy)] {
        for quality in [75u8, 90] {
            let opts = JpegOptions {
                quality,
                max_width: 960,
            };
            let n = 50;
            let start = Instant::now();
            let mut bytes = 0;
            for i in 0..n {
                match encode_rgb(px, w, h, i, opts) {
                    Ok(j) => bytes = j.bytes.len(),
                    Err(e) => {
                        eprintln!("encode failed: {e}");
                        std::process::exit(1);
                    }
                }
            }
            let ms = start.elapsed().as_secs_f64() * 1e3 / n as f64;
            println!("| {name} | {quality} | {ms:.2} | {bytes} |");
        }
    }
}
