//! A small software rasteriser for the pixel tasks: anti-aliased thick segments and discs on a grey-scale
//! canvas. No GL context, deterministic to the bit, and fast enough for well over 50 k frames/s at 32×32
//! (`hippo-actor bench` measures it).
//!
//! World coordinates map to the frame so that the square `[-extent, extent]^2` fills it, `+y` pointing up.
//! A pixel's value is the maximum of the primitives' coverages times their intensities, coverage being a
//! one-pixel-wide linear ramp at the shape's edge.

/// A square grey-scale frame viewed as a window onto the world.
#[derive(Debug)]
pub struct Canvas<'a> {
    pixels: &'a mut [f32],
    size: usize,
    /// Pixels per world unit.
    scale: f64,
    extent: f64,
}

impl<'a> Canvas<'a> {
    /// Wraps `pixels` (length `size * size`, row-major, row 0 at the top) and clears it to black.
    pub fn new(pixels: &'a mut [f32], size: usize, extent: f64) -> Self {
        assert_eq!(pixels.len(), size * size, "canvas buffer does not match its size");
        pixels.fill(0.0);
        Canvas { pixels, size, scale: size as f64 / (2.0 * extent), extent }
    }

    /// World point to continuous pixel coordinates (column, row).
    fn to_pixel(&self, p: [f64; 2]) -> [f64; 2] {
        [(p[0] + self.extent) * self.scale, (self.extent - p[1]) * self.scale]
    }

    /// A segment from `a` to `b` with round caps, `radius` in world units.
    pub fn segment(&mut self, a: [f64; 2], b: [f64; 2], radius: f64, intensity: f32) {
        let (a, b) = (self.to_pixel(a), self.to_pixel(b));
        let r = radius * self.scale;
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        self.shade(
            a[0].min(b[0]) - r,
            a[0].max(b[0]) + r,
            a[1].min(b[1]) - r,
            a[1].max(b[1]) + r,
            |px, py| {
                let (qx, qy) = (px - a[0], py - a[1]);
                let t = if len2 > 0.0 { ((qx * dx + qy * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
                let (ex, ey) = (qx - t * dx, qy - t * dy);
                r + 0.5 - (ex * ex + ey * ey).sqrt()
            },
            intensity,
        );
    }

    /// A filled disc centred at `c`, `radius` in world units.
    pub fn disc(&mut self, c: [f64; 2], radius: f64, intensity: f32) {
        let c = self.to_pixel(c);
        let r = radius * self.scale;
        self.shade(
            c[0] - r,
            c[0] + r,
            c[1] - r,
            c[1] + r,
            |px, py| r + 0.5 - ((px - c[0]).powi(2) + (py - c[1]).powi(2)).sqrt(),
            intensity,
        );
    }

    /// Visits the pixels whose centres lie in the (padded) box and blends in `coverage(x, y)` clamped to
    /// `[0, 1]`, where `coverage` is the signed distance inside the shape plus half a pixel.
    fn shade(&mut self, x0: f64, x1: f64, y0: f64, y1: f64, coverage: impl Fn(f64, f64) -> f64, intensity: f32) {
        let n = self.size as f64;
        let lo = |v: f64| (v - 1.0).floor().clamp(0.0, n) as usize;
        let hi = |v: f64| (v + 1.0).ceil().clamp(0.0, n) as usize;
        for row in lo(y0)..hi(y1) {
            let py = row as f64 + 0.5;
            let line = &mut self.pixels[row * self.size..(row + 1) * self.size];
            for (col, px) in line.iter_mut().enumerate().take(hi(x1)).skip(lo(x0)) {
                let c = coverage(col as f64 + 0.5, py).clamp(0.0, 1.0) as f32 * intensity;
                if c > *px {
                    *px = c;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disc_covers_its_area_and_nothing_far_away() {
        let mut buf = vec![0.0f32; 64 * 64];
        let mut c = Canvas::new(&mut buf, 64, 1.0);
        c.disc([0.5, 0.5], 0.25, 1.0);
        // Area of the disc in pixels: pi * (0.25 * 32)^2 ~ 201.
        let area: f32 = buf.iter().sum();
        assert!((area - 201.06).abs() < 4.0, "{area}");
        // The disc sits in the top-right quadrant (+y is up).
        assert_eq!(buf[16 * 64 + 48], 1.0);
        assert_eq!(buf[56 * 64 + 16], 0.0);
    }

    #[test]
    fn segment_is_drawn_between_its_ends() {
        let mut buf = vec![0.0f32; 32 * 32];
        let mut c = Canvas::new(&mut buf, 32, 1.0);
        c.segment([0.0, 0.0], [0.0, 0.9], 0.05, 0.5);
        // Pixel centres half a pixel beside the segment get its radius (0.8 px) of coverage, scaled by the
        // intensity; below the pivot nothing is drawn.
        assert!((buf[5 * 32 + 16] - 0.4).abs() < 1e-6 && (buf[5 * 32 + 15] - 0.4).abs() < 1e-6);
        assert_eq!(buf[28 * 32 + 16], 0.0);
        assert!(buf.iter().all(|&v| (0.0..=0.5).contains(&v)));
    }
}
