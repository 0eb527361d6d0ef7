//! Learning curves as PNG: mean evaluation return against environment steps with a band (±1 std, or the
//! range over seeds), one colour per series, dashed where asked (an oracle); water-maze trajectories; and
//! strips of frames of one episode from the tasks' scenes. Drawn with a tiny built-in rasteriser and 5×7
//! bitmap font, so plotting needs no system fonts or GUI libraries (it runs the same in a container).

use std::path::Path;

use anyhow::{Context, Result};

use crate::eval::EvalResult;

/// One curve: `(x, y, band low, band high)` points; drawn dashed with `dashed`.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64, f64, f64)>,
    pub dashed: bool,
}

const W: usize = 900;
const H: usize = 540;
const LEFT: usize = 110;
const RIGHT: usize = 30;
const TOP: usize = 50;
const BOTTOM: usize = 80;
const COLOURS: [[u8; 3]; 10] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [23, 190, 207],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
];

/// The run's learning curve from its evaluations.
pub fn learning_curve(path: &Path, task: &str, algorithm: &str, evals: &[EvalResult]) -> Result<()> {
    let series = Series {
        label: algorithm.to_uppercase(),
        points: evals
            .iter()
            .map(|e| (e.env_steps as f64, e.return_mean, e.return_mean - e.return_std, e.return_mean + e.return_std))
            .collect(),
        dashed: false,
    };
    curves(path, &format!("{task}: evaluation return (mean +- std)"), "environment steps", "return", &[series])
}

/// Several curves on one chart.
pub fn curves(path: &Path, title: &str, xlabel: &str, ylabel: &str, series: &[Series]) -> Result<()> {
    let mut c = Canvas::new();
    let pts = series.iter().flat_map(|s| s.points.iter()).filter(|p| p.1.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (0.0f64, 1.0f64, f64::MAX, f64::MIN);
    for &(x, m, lo, hi) in pts {
        x1 = x1.max(x);
        y0 = y0.min(if lo.is_finite() { lo } else { m });
        y1 = y1.max(if hi.is_finite() { hi } else { m });
    }
    if y0 > y1 {
        (y0, y1) = (0.0, 1.0);
    }
    if (y1 - y0).abs() < 1e-9 {
        (y0, y1) = (y0 - 1.0, y1 + 1.0);
    }
    let (xs, ys) = (ticks(x0, x1), ticks(y0, y1));
    (x0, x1) = (x0.min(xs[0]), x1.max(*xs.last().unwrap_or(&x1)));
    (y0, y1) = (y0.min(ys[0]), y1.max(*ys.last().unwrap_or(&y1)));
    let (pw, ph) = ((W - LEFT - RIGHT) as f64, (H - TOP - BOTTOM) as f64);
    let px = |x: f64| LEFT as f64 + (x - x0) / (x1 - x0) * pw;
    let py = |y: f64| TOP as f64 + (1.0 - (y - y0) / (y1 - y0)) * ph;
    for &t in &xs {
        c.line(px(t), TOP as f64, px(t), (H - BOTTOM) as f64, [225; 3], 1.0);
        let label = number(t);
        c.text(px(t) - text_width(&label, 2) as f64 / 2.0, (H - BOTTOM + 10) as f64, &label, 2, [60; 3]);
    }
    for &t in &ys {
        c.line(LEFT as f64, py(t), (W - RIGHT) as f64, py(t), [225; 3], 1.0);
        let label = number(t);
        c.text(LEFT as f64 - 10.0 - text_width(&label, 2) as f64, py(t) - 7.0, &label, 2, [60; 3]);
    }
    c.rect_outline(LEFT, TOP, W - RIGHT, H - BOTTOM, [0; 3]);
    for (k, s) in series.iter().enumerate() {
        let col = COLOURS[k % COLOURS.len()];

        let pts: Vec<_> = s.points.iter().filter(|p| p.1.is_finite()).collect();
        let edges = |p: &(f64, f64, f64, f64)| {
            (if p.3.is_finite() { p.3 } else { p.1 }, if p.2.is_finite() { p.2 } else { p.1 })
        };
        for w in pts.windows(2) {
            let (a, b) = (w[0], w[1]);
            let ((ha, la), (hb, lb)) = (edges(a), edges(b));
            c.band(px(a.0), py(ha), py(la), px(b.0), py(hb), py(lb), col);
        }
        for w in pts.windows(2) {
            let (ax, ay, bx, by) = (px(w[0].0), py(w[0].1), px(w[1].0), py(w[1].1));
            if s.dashed {
                // Dashes of 8 px with gaps of 6, along the segment.
                let len = (bx - ax).hypot(by - ay).max(1e-9);
                let mut d = 0.0;
                while d < len {
                    let e = (d + 8.0).min(len);
                    let at = |t: f64| (ax + (bx - ax) * t / len, ay + (by - ay) * t / len);
                    let ((x0, y0), (x1, y1)) = (at(d), at(e));
                    c.line(x0, y0, x1, y1, col, 2.5);
                    d += 14.0;
                }
            } else {
                c.line(ax, ay, bx, by, col, 2.5);
            }
        }
        for p in &pts {
            c.disc(px(p.0), py(p.1), 3.5, col);
        }
    }
    // Every curve's points, and points along its segments and band edges, in pixels: the legend goes
    // where the fewest of them are.
    let mut drawn = Vec::new();
    for s in series {
        let pts: Vec<_> = s.points.iter().filter(|p| p.1.is_finite()).collect();
        for w in pts.windows(2) {
            for i in 0..=16 {
                let t = f64::from(i) / 16.0;
                let x = w[0].0 + (w[1].0 - w[0].0) * t;
                for (a, b) in [(w[0].1, w[1].1), (w[0].2, w[1].2), (w[0].3, w[1].3)] {
                    if a.is_finite() && b.is_finite() {
                        drawn.push((px(x), py(a + (b - a) * t)));
                    }
                }
            }
        }
        drawn.extend(pts.iter().map(|p| (px(p.0), py(p.1))));
    }
    legend(&mut c, series, &drawn);
    c.text((W / 2) as f64 - text_width(title, 2) as f64 / 2.0, 16.0, title, 2, [0; 3]);
    c.text((W / 2) as f64 - text_width(xlabel, 2) as f64 / 2.0, (H - 35) as f64, xlabel, 2, [0; 3]);
    c.text_vertical(14.0, (H / 2) as f64 + text_width(ylabel, 2) as f64 / 2.0, ylabel, 2, [0; 3]);
    c.save(path)
}

/// The curves' legend in the plot's corner that the fewest of the `drawn` pixels fall in: top left
/// unless a curve runs through it.
fn legend(c: &mut Canvas, series: &[Series], drawn: &[(f64, f64)]) {
    let widest = series.iter().map(|s| text_width(&s.label, 2)).max().unwrap_or(0);
    let (lw, lh) = (65.0 + widest as f64, 12.0 + 22.0 * series.len() as f64);
    let (l, r, t, b) = (LEFT as f64, (W - RIGHT) as f64, TOP as f64, (H - BOTTOM) as f64);
    let corners = [(l, t), (r - lw, t), (l, b - lh), (r - lw, b - lh)];
    let covered = |&(cx, cy): &(f64, f64)| {
        drawn.iter().filter(|&&(x, y)| x >= cx && x <= cx + lw && y >= cy && y <= cy + lh).count()
    };
    let (lx, top) = corners.iter().copied().min_by_key(covered).unwrap_or((l, t));
    for (k, s) in series.iter().enumerate() {
        let col = COLOURS[k % COLOURS.len()];
        let ly = top + 12.0 + 22.0 * k as f64;
        if s.dashed {
            c.line(lx + 15.0, ly + 7.0, lx + 25.0, ly + 7.0, col, 3.0);
            c.line(lx + 35.0, ly + 7.0, lx + 45.0, ly + 7.0, col, 3.0);
        } else {
            c.line(lx + 15.0, ly + 7.0, lx + 45.0, ly + 7.0, col, 3.0);
        }
        c.text(lx + 55.0, ly, &s.label, 2, [0; 3]);
    }
}

/// The paper's figure 3b: per agent, bars of the mean steps to the platform on attempts 1, 2 and 3, each
/// relative to attempt 1 over the same episodes, averaged over seeds, with a whisker from the lowest seed
/// to the highest and each seed's value as a dot. `agents` holds per agent its label and per seed
/// `[attempt 2 / 1, attempt 3 / 1]` (attempt 1 is 1 by definition).
pub fn attempt_bars(path: &Path, title: &str, agents: &[(String, Vec<[f64; 2]>)]) -> Result<()> {
    let mut c = Canvas::new();
    let top =
        agents.iter().flat_map(|(_, s)| s.iter().flatten()).copied().filter(|v| v.is_finite()).fold(1.0, f64::max);
    let ys = ticks(0.0, top * 1.05);
    let y1 = ys.last().copied().unwrap_or(1.0).max(top);
    let ph = (H - TOP - BOTTOM) as f64;
    let py = |y: f64| TOP as f64 + (1.0 - y / y1) * ph;
    for &t in &ys {
        c.line(LEFT as f64, py(t), (W - RIGHT) as f64, py(t), [225; 3], 1.0);
        let label = number(t);
        c.text(LEFT as f64 - 10.0 - text_width(&label, 2) as f64, py(t) - 7.0, &label, 2, [60; 3]);
    }
    c.rect_outline(LEFT, TOP, W - RIGHT, H - BOTTOM, [0; 3]);
    let slot = (W - LEFT - RIGHT) as f64 / agents.len().max(1) as f64;
    let bar = (slot / 4.5).min(60.0);
    for (k, (label, seeds)) in agents.iter().enumerate() {
        let centre = LEFT as f64 + slot * (k as f64 + 0.5);
        for j in 0..3 {
            let values: Vec<f64> =
                seeds.iter().map(|s| if j == 0 { 1.0 } else { s[j - 1] }).filter(|v| v.is_finite()).collect();
            if values.is_empty() {
                continue;
            }
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            let x0 = centre + (j as f64 - 1.5) * bar;
            let col = ATTEMPT_COLOURS[j];
            for x in x0.round() as i64..(x0 + bar - 4.0).round() as i64 {
                c.line(x as f64 + 0.5, py(mean), x as f64 + 0.5, py(0.0), col, 1.0);
            }
            let xm = x0 + (bar - 4.0) / 2.0;
            let (lo, hi) = values.iter().fold((f64::MAX, f64::MIN), |(l, h), &v| (l.min(v), h.max(v)));
            if hi > lo {
                c.line(xm, py(lo), xm, py(hi), [0; 3], 2.0);
                c.line(xm - 6.0, py(lo), xm + 6.0, py(lo), [0; 3], 2.0);
                c.line(xm - 6.0, py(hi), xm + 6.0, py(hi), [0; 3], 2.0);
                for &v in &values {
                    c.disc(xm, py(v), 3.0, [40; 3]);
                }
            }
        }
        let text = format!("{label} ({} seed{})", seeds.len(), if seeds.len() == 1 { "" } else { "s" });
        c.text(centre - text_width(&text, 2) as f64 / 2.0, (H - BOTTOM + 10) as f64, &text, 2, [0; 3]);
    }
    let mut x = LEFT as f64 + 15.0;
    for (label, col) in
        [("attempt 1", ATTEMPT_COLOURS[0]), ("attempt 2", ATTEMPT_COLOURS[1]), ("attempt 3", ATTEMPT_COLOURS[2])]
    {
        c.line(x, TOP as f64 + 19.0, x + 24.0, TOP as f64 + 19.0, col, 8.0);
        c.text(x + 32.0, TOP as f64 + 12.0, label, 2, [0; 3]);
        x += 56.0 + text_width(label, 2) as f64;
    }
    c.text((W / 2) as f64 - text_width(title, 2) as f64 / 2.0, 16.0, title, 2, [0; 3]);
    let ylabel = "steps to the platform / attempt 1";
    c.text_vertical(14.0, (H / 2) as f64 + text_width(ylabel, 2) as f64 / 2.0, ylabel, 2, [0; 3]);
    c.save(path)
}

/// Colours of attempts 1, 2, 3 in a trajectory plot (the paper's purple, blue, yellow); later ones grey.
const ATTEMPT_COLOURS: [[u8; 3]; 3] = [[128, 60, 170], [31, 119, 180], [225, 170, 0]];
const PLATFORM_COLOUR: [u8; 3] = [190, 228, 190];

/// Water-maze episodes as the paper's figure 3 draws them: per episode the tank, the hidden platform and
/// the path of each attempt, a dot where each starts. Up to six episodes, three to a row.
pub fn maze_trajectories(path: &Path, title: &str, episodes: &[crate::reports::MazeTrajectory]) -> Result<()> {
    use tasks::watermaze::{PLATFORM_RADIUS, TANK_RADIUS};
    let mut c = Canvas::new();
    let (cols, top) = (3usize, 60.0);
    let (pw, ph) = (W as f64 / cols as f64, (H as f64 - top) / 2.0);
    let radius = 0.42 * pw.min(ph) - 4.0;
    for (k, e) in episodes.iter().take(2 * cols).enumerate() {
        let (cx, cy) = (pw * ((k % cols) as f64 + 0.5), top + ph * ((k / cols) as f64 + 0.5));
        let to_px = |p: [f64; 2]| (cx + p[0] / TANK_RADIUS * radius, cy - p[1] / TANK_RADIUS * radius);
        let (px, py) = to_px(e.platform);
        c.disc(px, py, PLATFORM_RADIUS / TANK_RADIUS * radius, PLATFORM_COLOUR);
        let n = 96;
        for i in 0..n {
            let (a, b) =
                (i as f64 / n as f64 * std::f64::consts::TAU, (i + 1) as f64 / n as f64 * std::f64::consts::TAU);
            c.line(
                cx + radius * a.cos(),
                cy + radius * a.sin(),
                cx + radius * b.cos(),
                cy + radius * b.sin(),
                [0; 3],
                1.5,
            );
        }
        for (j, attempt) in e.attempts.iter().enumerate() {
            let col = ATTEMPT_COLOURS.get(j).copied().unwrap_or([170; 3]);
            for w in attempt.windows(2) {
                let ((x0, y0), (x1, y1)) = (to_px(w[0]), to_px(w[1]));
                c.line(x0, y0, x1, y1, col, if j < 3 { 2.0 } else { 1.0 });
            }
            if let Some(&first) = attempt.first() {
                let (x, y) = to_px(first);
                c.disc(x, y, 3.5, col);
            }
        }
        let label = format!("episode {}, {} moves", k + 1, e.attempts.len().saturating_sub(1));
        c.text(cx - text_width(&label, 2) as f64 / 2.0, cy + radius + 5.0, &label, 2, [60; 3]);
    }
    c.text((W / 2) as f64 - text_width(title, 2) as f64 / 2.0, 12.0, title, 2, [0; 3]);
    let mut x = W as f64 / 2.0 - 230.0;
    for (label, col) in [("attempt 1", ATTEMPT_COLOURS[0]), ("2", ATTEMPT_COLOURS[1]), ("3", ATTEMPT_COLOURS[2])]
        .into_iter()
        .chain([("later", [170; 3]), ("platform", PLATFORM_COLOUR)])
    {
        c.line(x, 41.0, x + 24.0, 41.0, col, 4.0);
        c.text(x + 30.0, 35.0, label, 2, [0; 3]);
        x += 42.0 + text_width(label, 2) as f64;
    }
    c.save(path)
}

/// Frames of one episode side by side (the paper's figure 2c-d), `per_row` to a row, each titled by its
/// label: the task's [`tasks::scene::Scene`] at that step, with a legend of the parts below the title.
pub fn frame_strip(path: &Path, title: &str, frames: &[(String, tasks::scene::Scene)], per_row: usize) -> Result<()> {
    use tasks::scene::Role;
    anyhow::ensure!(!frames.is_empty() && per_row > 0, "no frames to draw");
    let size = 200usize;
    let tiles = Tiles::new(frames.len(), per_row, (size, size), 64);
    let mut c = tiles.canvas(title);
    for (k, (label, scene)) in frames.iter().enumerate() {
        let (x0, y0) = tiles.corner(k);
        let scale = size as f64 / (2.0 * scene.extent);
        let to_px =
            |p: [f64; 2]| (x0 as f64 + (p[0] + scene.extent) * scale, y0 as f64 + (scene.extent - p[1]) * scale);
        c.rect_outline(x0, y0, x0 + size, y0 + size, [150; 3]);
        for s in &scene.shapes {
            let ((ax, ay), (bx, by)) = (to_px(s.a), to_px(s.b));
            c.line(ax, ay, bx, by, s.role.rgb(), (2.0 * s.radius * scale).max(1.5));
        }
        tiles.label(&mut c, k, label);
    }
    let present: Vec<Role> = [Role::Body, Role::Effector, Role::Object, Role::Goal, Role::GoalUnseen]
        .into_iter()
        .filter(|r| frames.iter().any(|(_, s)| s.shapes.iter().any(|sh| sh.role == *r)))
        .collect();
    let name = |r: Role| match r {
        Role::Body => "arm",
        Role::Effector => "hand",
        Role::Object => "payload",
        Role::Goal => "goal, seen",
        Role::GoalUnseen => "goal, unseen",
    };
    let mut x = 10.0;
    for r in present {
        c.line(x, 40.0, x + 24.0, 40.0, r.rgb(), 6.0);
        c.text(x + 30.0, 34.0, name(r), 2, [0; 3]);
        x += 42.0 + text_width(name(r), 2) as f64;
    }
    c.save(path)
}

/// The layout of the strips: pictures of `cell` (width, height) pixels, each under its label, `cols` to
/// a row, below a title band `top` pixels high.
struct Tiles {
    cols: usize,
    rows: usize,
    cell: (usize, usize),
    top: usize,
}

impl Tiles {
    const GAP: usize = 10;
    const LABEL_H: usize = 26;

    fn new(n: usize, per_row: usize, cell: (usize, usize), top: usize) -> Self {
        let cols = per_row.min(n).max(1);
        Tiles { cols, rows: n.div_ceil(cols), cell, top }
    }

    /// A white canvas that holds every tile and the title, with the title drawn.
    fn canvas(&self, title: &str) -> Canvas {
        let (cw, ch) = self.cell;
        let w = Self::GAP + self.cols * (cw + Self::GAP);
        let h = self.top + self.rows * (ch + Self::LABEL_H + Self::GAP);
        let mut c = Canvas::sized(w.max(text_width(title, 2) + 20), h);
        c.text((c.w as f64 - text_width(title, 2) as f64) / 2.0, 10.0, title, 2, [0; 3]);
        c
    }

    /// The top-left corner of tile `k`'s picture (below its label).
    fn corner(&self, k: usize) -> (usize, usize) {
        let (cw, ch) = self.cell;
        let x = Self::GAP + (k % self.cols) * (cw + Self::GAP);
        let y = self.top + (k / self.cols) * (ch + Self::LABEL_H + Self::GAP) + Self::LABEL_H;
        (x, y)
    }

    /// Tile `k`'s label, centred above its picture.
    fn label(&self, c: &mut Canvas, k: usize, label: &str) {
        let (x, y) = self.corner(k);
        let x = x as f64 + (self.cell.0 as f64 - text_width(label, 2) as f64) / 2.0;
        c.text(x, (y - Self::LABEL_H + 4) as f64, label, 2, [0; 3]);
    }
}

/// A pixel task's frames side by side, `per_row` to a row, each titled by its label: every frame pixel
/// a square block, black 0 to white 1 (values outside are clamped), as the agent saw it.
pub fn pixel_strip(
    path: &Path,
    title: &str,
    shape: tasks::FrameShape,
    frames: &[(String, Vec<f32>)],
    per_row: usize,
) -> Result<()> {
    anyhow::ensure!(!frames.is_empty() && per_row > 0, "no frames to draw");
    let n = shape.height * shape.width;
    if let Some((label, f)) = frames.iter().find(|(_, f)| f.len() != n) {
        anyhow::bail!("frame {label:?} has {} pixels, not {}x{}", f.len(), shape.height, shape.width);
    }
    let block = (160 / shape.height.max(shape.width)).max(1);
    let (fw, fh) = (shape.width * block, shape.height * block);
    let tiles = Tiles::new(frames.len(), per_row, (fw, fh), 40);
    let mut c = tiles.canvas(title);
    for (k, (label, frame)) in frames.iter().enumerate() {
        let (x0, y0) = tiles.corner(k);
        for (i, v) in frame.iter().enumerate() {
            let grey = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
            let (px, py) = (x0 + (i % shape.width) * block, y0 + (i / shape.width) * block);
            for y in py..py + block {
                let row = (y * c.w + px) * 3;
                c.rgb[row..row + 3 * block].fill(grey);
            }
        }
        c.rect_outline(x0 - 1, y0 - 1, x0 + fw, y0 + fh, [150; 3]);
        tiles.label(&mut c, k, label);
    }
    c.save(path)
}

/// About five round tick values covering `[lo, hi]`.
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let raw = (hi - lo) / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].into_iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
    let mut t = (lo / step).floor() * step;
    let mut out = Vec::new();
    while t < hi + step * 0.999 && out.len() < 20 {
        out.push(t);
        t += step;
    }
    out
}

fn number(v: f64) -> String {
    let a = v.abs();
    if a >= 10_000.0 {
        format!("{}K", (v / 1000.0).round())
    } else if a >= 10.0 || a == 0.0 {
        format!("{}", v.round())
    } else {
        format!("{v:.2}").trim_end_matches('0').trim_end_matches('.').to_owned()
    }
}

struct Canvas {
    rgb: Vec<u8>,
    w: usize,
    h: usize,
}

impl Canvas {
    /// A white chart of the standard size.
    fn new() -> Self {
        Canvas::sized(W, H)
    }

    fn sized(w: usize, h: usize) -> Self {
        Canvas { rgb: vec![255; w * h * 3], w, h }
    }

    fn blend(&mut self, x: i64, y: i64, col: [u8; 3], alpha: f64) {
        if x < 0 || y < 0 || x >= self.w as i64 || y >= self.h as i64 || alpha <= 0.0 {
            return;
        }
        let i = (y as usize * self.w + x as usize) * 3;
        let a = alpha.min(1.0);
        for k in 0..3 {
            let old = f64::from(self.rgb[i + k]);
            self.rgb[i + k] = (old + (f64::from(col[k]) - old) * a).round() as u8;
        }
    }

    /// Anti-aliased thick line (distance to the segment).
    fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, col: [u8; 3], width: f64) {
        let r = width / 2.0;
        let (dx, dy) = (x1 - x0, y1 - y0);
        let len2 = dx * dx + dy * dy;
        let (minx, maxx) = (x0.min(x1) - r - 1.0, x0.max(x1) + r + 1.0);
        let (miny, maxy) = (y0.min(y1) - r - 1.0, y0.max(y1) + r + 1.0);
        for y in miny.floor() as i64..=maxy.ceil() as i64 {
            for x in minx.floor() as i64..=maxx.ceil() as i64 {
                let (qx, qy) = (x as f64 + 0.5 - x0, y as f64 + 0.5 - y0);
                let t = if len2 > 0.0 { ((qx * dx + qy * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
                let d = ((qx - t * dx).powi(2) + (qy - t * dy).powi(2)).sqrt();
                self.blend(x, y, col, r + 0.5 - d);
            }
        }
    }

    fn disc(&mut self, cx: f64, cy: f64, r: f64, col: [u8; 3]) {
        self.line(cx, cy, cx, cy, col, 2.0 * r);
    }

    /// Fills between an upper and a lower edge from x `xa` to `xb` (the std band).
    #[allow(clippy::too_many_arguments)]
    fn band(&mut self, xa: f64, ua: f64, la: f64, xb: f64, ub: f64, lb: f64, col: [u8; 3]) {
        for x in xa.floor() as i64..=xb.ceil() as i64 {
            let t = if xb > xa { ((x as f64 + 0.5 - xa) / (xb - xa)).clamp(0.0, 1.0) } else { 0.0 };
            let (u, l) = (ua + t * (ub - ua), la + t * (lb - la));
            for y in u.floor() as i64..=l.ceil() as i64 {
                let cover = ((y as f64 + 1.0).min(l) - (y as f64).max(u)).clamp(0.0, 1.0);
                // Translucent, so overlapping bands stay readable.
                self.blend(x, y, col, 0.18 * cover);
            }
        }
    }

    fn rect_outline(&mut self, x0: usize, y0: usize, x1: usize, y1: usize, col: [u8; 3]) {
        let (x0, y0, x1, y1) = (x0 as f64, y0 as f64, x1 as f64, y1 as f64);
        self.line(x0, y0, x1, y0, col, 1.0);
        self.line(x0, y1, x1, y1, col, 1.0);
        self.line(x0, y0, x0, y1, col, 1.0);
        self.line(x1, y0, x1, y1, col, 1.0);
    }

    fn text(&mut self, x: f64, y: f64, s: &str, scale: usize, col: [u8; 3]) {
        let (x, y) = (x.round() as i64, y.round() as i64);
        self.glyphs(s, scale, col, |along, across| (x + along, y + across));
    }

    /// Text rotated 90° counter-clockwise, starting at the bottom.
    fn text_vertical(&mut self, x: f64, y: f64, s: &str, scale: usize, col: [u8; 3]) {
        let (x, y) = (x.round() as i64, y.round() as i64);
        self.glyphs(s, scale, col, |along, across| (x + across, y - along));
    }

    /// Draws `s` with pixel offsets `along` the line of text and `across` it, placed by `at`.
    fn glyphs(&mut self, s: &str, scale: usize, col: [u8; 3], at: impl Fn(i64, i64) -> (i64, i64)) {
        for (k, ch) in s.chars().enumerate() {
            for (row, bits) in glyph(ch).iter().enumerate() {
                for colx in (0..5).filter(|c| bits >> (4 - c) & 1 == 1) {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let along = (k * 6 * scale + colx * scale + dx) as i64;
                            let (px, py) = at(along, (row * scale + dy) as i64);
                            self.blend(px, py, col, 1.0);
                        }
                    }
                }
            }
        }
    }

    fn save(&self, path: &Path) -> Result<()> {
        let tmp = path.with_extension("png.tmp");
        let file = std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), self.w as u32, self.h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header()?;
        writer.write_image_data(&self.rgb)?;
        writer.finish()?;
        std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }
}

fn text_width(s: &str, scale: usize) -> usize {
    s.chars().count() * 6 * scale
}

/// 5×7 glyphs, one row per byte (bit 4 is the leftmost pixel). Lower case is drawn as upper case.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '/' => [0x01, 0x02, 0x02, 0x04, 0x08, 0x08, 0x10],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F],
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        _ => [0; 7],
    }
}
