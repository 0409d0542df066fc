//! Sub-pixel corner refinement: each tag edge re-located on the full-resolution image and the
//! corners re-computed as the intersections of straight lines fitted to those edges.
//!
//! Why our own: the reference library's `refine_edges` (3.4.5, with bilinear sampling) moves
//! the quads of small tags enough that some then fail to decode, so the detector runs with it
//! off and the corners are refined here instead, after decoding. Each edge point comes from the
//! intensity profile across the edge, between the tag's black border and the white quiet zone
//! next to it (see `fit_edge`), and with a lens model the lines are fitted in undistorted
//! coordinates, where tag edges really are straight.

use super::family::{BORDER_CELLS, Pattern, TOTAL_CELLS};
use super::model::CameraModel;

/// Corners move at most this much (px), or by 10 % of the shorter side, before a refinement is
/// distrusted and the detector's corners kept.
const MAX_SHIFT_PX: f64 = 1.5;
/// Least black-to-white step (DN) for an edge sample to count.
const MIN_CONTRAST_DN: f64 = 12.0;

/// [`refine_corners`], then for a tag whose shortest side is under `model_below_px` and whose
/// cells are known, each edge again from the blurred-cell model ([`small_tag_edge`]): on small
/// tags the one-cell black border never reaches black and a half-way threshold reads the tag
/// 0.3–0.8 % large. Returns whether the corners changed.
pub fn refine_tag_corners(
    luma: &[u8],
    width: u32,
    height: u32,
    corners: &mut [[f64; 2]; 4],
    lens: Option<&CameraModel>,
    pattern: Option<&Pattern>,
    model_below_px: f64,
) -> bool {
    if !refine_corners(luma, width, height, corners, lens) {
        return false;
    }
    let side = shortest_side(corners);
    if let Some(pattern) = pattern
        && side < model_below_px
    {
        let img = Image {
            data: luma,
            w: width as usize,
            h: height as usize,
        };
        // The cells' places along each edge come from the corners, so a second round, from
        // the first's corners, refits with them in place.
        for _ in 0..2 {
            let mut lines = [Line::default(); 4];
            for (e, line) in lines.iter_mut().enumerate() {
                match small_tag_edge(&img, corners, e, lens, pattern) {
                    Some(l) => *line = l,
                    None => return true,
                }
            }
            let before = *corners;
            if !corners_from_lines(&lines, corners, lens, 0.1 * side) {
                break;
            }
            // Settled: the cells were already where the first round put them.
            if (0..4).all(|k| dist(before[k], corners[k]) < 0.03) {
                break;
            }
        }
    }
    true
}

/// Intersects the four lines (in the fitting coordinates: undistorted with a lens) into corners,
/// in place, if none moves more than `limit_px`; `false` leaves them.
fn corners_from_lines(
    lines: &[Line; 4],
    corners: &mut [[f64; 2]; 4],
    lens: Option<&CameraModel>,
    limit_px: f64,
) -> bool {
    let mut out = *corners;
    for k in 0..4 {
        // Corner k joins edge k−1 (from corner k−1 to k) and edge k (from k to k+1).
        let Some(p) = intersect(&lines[(k + 3) % 4], &lines[k]) else {
            return false;
        };
        let p = match lens {
            Some(m) => {
                let n = [(p[0] - m.cx_px) / m.fx_px, (p[1] - m.cy_px) / m.fy_px];
                match m.project(&nalgebra::Vector3::new(n[0], n[1], 1.0)) {
                    Some(px) => px,
                    None => return false,
                }
            }
            None => p,
        };
        if !(p[0].is_finite() && p[1].is_finite()) || dist(p, corners[k]) > limit_px {
            return false;
        }
        out[k] = p;
    }
    *corners = out;
    true
}

fn shortest_side(corners: &[[f64; 2]; 4]) -> f64 {
    (0..4)
        .map(|i| dist(corners[i], corners[(i + 1) % 4]))
        .fold(f64::INFINITY, f64::min)
}

/// Refines four corners (canonical order, OpenCV pixel convention) in place; returns whether they
/// were changed. `lens`, when given, straightens the edges before fitting.
pub fn refine_corners(
    luma: &[u8],
    width: u32,
    height: u32,
    corners: &mut [[f64; 2]; 4],
    lens: Option<&CameraModel>,
) -> bool {
    let img = Image {
        data: luma,
        w: width as usize,
        h: height as usize,
    };
    let centre = centre_of(corners);
    let mut lines = [Line::default(); 4];
    for (e, line) in lines.iter_mut().enumerate() {
        let Some(l) = fit_edge(&img, corners, e, centre, lens) else {
            return false;
        };
        *line = l;
    }
    let side = shortest_side(corners);
    corners_from_lines(
        &lines,
        corners,
        lens,
        MAX_SHIFT_PX.max(0.1 * side).min(0.25 * side),
    )
}

struct Image<'a> {
    data: &'a [u8],
    w: usize,
    h: usize,
}

impl Image<'_> {
    /// Bilinear sample with pixel centres at integers; `None` outside the image.
    fn sample(&self, x: f64, y: f64) -> Option<f64> {
        if !(x >= 0.0 && y >= 0.0 && x <= (self.w - 1) as f64 && y <= (self.h - 1) as f64) {
            return None;
        }
        let x0 = (x.floor() as usize).min(self.w - 2);
        let y0 = (y.floor() as usize).min(self.h - 2);
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let p = |xx: usize, yy: usize| self.data[yy * self.w + xx] as f64;
        Some(
            (1.0 - fx) * (1.0 - fy) * p(x0, y0)
                + fx * (1.0 - fy) * p(x0 + 1, y0)
                + (1.0 - fx) * fy * p(x0, y0 + 1)
                + fx * fy * p(x0 + 1, y0 + 1),
        )
    }
}

/// A line through `p` with unit normal `n` (in the fitting coordinates).
#[derive(Clone, Copy, Debug, Default)]
struct Line {
    p: [f64; 2],
    n: [f64; 2],
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Where edge `e` (corner e to e+1) is: its start, length, direction, outward normal (away
/// from the tag's centre) and the tag's extent across it (to the opposite edge's middle, so
/// foreshortening counts). `None` for an edge under 4 px.
struct EdgeFrame {
    a: [f64; 2],
    len: f64,
    u: [f64; 2],
    n: [f64; 2],
    across: f64,
}

impl EdgeFrame {
    fn of(corners: &[[f64; 2]; 4], e: usize, centre: [f64; 2]) -> Option<Self> {
        let (a, b) = (corners[e], corners[(e + 1) % 4]);
        let len = dist(a, b);
        if len < 4.0 {
            return None;
        }
        let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let mut n = [-u[1], u[0]];
        let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
        if n[0] * (mid[0] - centre[0]) + n[1] * (mid[1] - centre[1]) < 0.0 {
            n = [-n[0], -n[1]];
        }
        let (c, d) = (corners[(e + 2) % 4], corners[(e + 3) % 4]);
        let opposite = [(c[0] + d[0]) / 2.0, (c[1] + d[1]) / 2.0];
        let across = ((mid[0] - opposite[0]) * n[0] + (mid[1] - opposite[1]) * n[1]).abs();
        Some(Self {
            a,
            len,
            u,
            n,
            across,
        })
    }
}

fn centre_of(corners: &[[f64; 2]; 4]) -> [f64; 2] {
    [
        corners.iter().map(|c| c[0]).sum::<f64>() / 4.0,
        corners.iter().map(|c| c[1]).sum::<f64>() / 4.0,
    ]
}

/// Edge points along edge `e` (corner e to e+1), then a weighted total-least-squares line
/// through them (one round of outlier rejection).
fn fit_edge(
    img: &Image,
    corners: &[[f64; 2]; 4],
    e: usize,
    centre: [f64; 2],
    lens: Option<&CameraModel>,
) -> Option<Line> {
    let EdgeFrame {
        a,
        len,
        u,
        n,
        across,
    } = EdgeFrame::of(corners, e, centre)?;
    // Half a cell of the 8-cell black square, measured across this edge (to the opposite edge,
    // so foreshortening counts): the profile stays within the black border on the inside and the
    // white quiet zone on the outside.
    let half = (0.5 * across / 8.0).clamp(0.75, 3.0);
    let step = 0.25;
    let nsteps = (2.0 * half / step).round() as usize;
    let count = (len as usize).clamp(8, 64);
    let mut pts: Vec<([f64; 2], f64)> = Vec::with_capacity(count);
    let mut profile = Vec::with_capacity(nsteps + 1);
    for i in 0..count {
        // Keep off the corners, where two edges blur into each other.
        let t = 0.12 + 0.76 * (i as f64 + 0.5) / count as f64;
        let q = [a[0] + t * len * u[0], a[1] + t * len * u[1]];
        profile.clear();
        let mut ok = true;
        for k in 0..=nsteps {
            let s = -half + k as f64 * step;
            match img.sample(q[0] + s * n[0], q[1] + s * n[1]) {
                Some(v) => profile.push(v),
                None => {
                    ok = false;
                    break;
                }
            }
        }
        if !ok {
            continue;
        }
        let Some((s, contrast)) = crossing(&profile, half, step) else {
            continue;
        };
        let p = [q[0] + s * n[0], q[1] + s * n[1]];
        let p = match lens {
            // Ideal (undistorted) pixel coordinates.
            Some(mdl) => match mdl.undistort(p) {
                Some(x) => [x[0] * mdl.fx_px + mdl.cx_px, x[1] * mdl.fy_px + mdl.cy_px],
                None => continue,
            },
            None => p,
        };
        pts.push((p, contrast));
    }
    if pts.len() < 5 {
        return None;
    }
    tls_rejecting_outliers(&pts)
}

/// Standard normal CDF, through Abramowitz & Stegun 7.1.26's erf (error < 1.5e-7, a few times
/// faster than a full-precision erf; the model evaluates it ~10⁴ times per edge).
fn phi_cdf(z: f64) -> f64 {
    let x = (z * std::f64::consts::FRAC_1_SQRT_2).abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-x * x).exp();
    0.5 * (1.0 + erf.copysign(z))
}

fn phi_pdf(z: f64) -> f64 {
    (-0.5 * z * z).exp() * 0.398_942_280_401_432_7
}

/// Depths (cells in from the edge: 0 = the border) the model of a small tag's edge draws.
const MODEL_DEPTHS: usize = 5;

/// Whether grid cell `g` along edge `e` (grid index 0..=9 from the quiet-zone cell before corner
/// e; 1 is the corner's border cell), `depth` cells in from the border, is white. Outside the
/// tag image: white (the quiet zone's panel).
fn cell_white(pattern: &Pattern, e: usize, g: usize, depth: usize) -> bool {
    let last = TOTAL_CELLS - 2; // 8, the far border
    if g == 0 || g > last || depth > last - 1 {
        return true;
    }
    let (r, c) = match e {
        0 => (last - depth, g),                   // bottom edge, BL → BR
        1 => (TOTAL_CELLS - 1 - g, last - depth), // right edge, BR → TR
        2 => (1 + depth, TOTAL_CELLS - 1 - g),    // top edge, TR → TL
        _ => (g, 1 + depth),                      // left edge, TL → BL
    };
    pattern[r][c]
}

/// Edge `e` of a small tag from a model of the image around it: the decoded cells (every cell's
/// colour is known, the quiet zone outside is white), blurred by an isotropic Gaussian of σ,
/// between the tag's black and white. Profiles across the edge at 12 points along it are fitted
/// (Gauss–Newton with Levenberg damping) for the edge line's offset and slope, σ, black and
/// white; the cells' places along the edge come from the current corners. No part of a cell
/// has to reach full black, which is what biases a threshold on tags of 1–3 px cells. `None`
/// (keep the threshold's edge) when the model does not fit: motion blur, occlusion, glare.
fn small_tag_edge(
    img: &Image,
    corners: &[[f64; 2]; 4],
    e: usize,
    lens: Option<&CameraModel>,
    pattern: &Pattern,
) -> Option<Line> {
    let EdgeFrame {
        a,
        len,
        u,
        n,
        across,
    } = EdgeFrame::of(corners, e, centre_of(corners))?;
    // Cell sizes across (depth) and along the edge.
    let (w, wa) = (across / BORDER_CELLS as f64, len / BORDER_CELLS as f64);
    if w <= 0.5 {
        return None;
    }
    let (inner, outer, step) = (3.0 * w, 1.5 * w, 0.5);
    let nsteps = ((inner + outer) / step).floor() as usize;
    struct Profile {
        /// Position along the edge from corner e, px.
        along: f64,
        values: Vec<f64>,
    }
    let mut profiles = Vec::new();
    for k in 1..=6 {
        for frac in [0.33, 0.67] {
            let along = (k as f64 + frac) * wa;
            let q = [a[0] + along * u[0], a[1] + along * u[1]];
            let values = (0..=nsteps)
                .map(|j| {
                    let s = -inner + j as f64 * step;
                    img.sample(q[0] + s * n[0], q[1] + s * n[1])
                })
                .collect::<Option<Vec<f64>>>()?;
            profiles.push(Profile { along, values });
        }
    }
    // Each profile's darkness per depth: Σ over the cells along the edge of black × the blur's
    // weight on that cell at the profile's place.
    let darkness = |pr: &Profile, sigma: f64| -> [f64; MODEL_DEPTHS] {
        let mut weight = [0.0; TOTAL_CELLS];
        for (g, wgt) in weight.iter_mut().enumerate() {
            let lo = (g as f64 - 1.0) * wa;
            *wgt = phi_cdf((lo + wa - pr.along) / sigma) - phi_cdf((lo - pr.along) / sigma);
        }
        std::array::from_fn(|depth| {
            (0..TOTAL_CELLS)
                .filter(|&g| !cell_white(pattern, e, g, depth))
                .map(|g| weight[g])
                .sum()
        })
    };
    // p = [offset (px, outward of the current edge), slope, σ (px), black, white]
    let levels = {
        let mut all: Vec<f64> = profiles
            .iter()
            .flat_map(|p| p.values.iter().copied())
            .collect();
        all.sort_by(f64::total_cmp);
        [all[all.len() / 50], all[all.len() - 1 - all.len() / 50]]
    };
    if levels[1] - levels[0] < MIN_CONTRAST_DN {
        return None;
    }
    // Residuals and (optionally) their Jacobian rows for offset, slope, black, white; σ's
    // column by a difference.
    let eval = |p: &[f64; 5], rows: Option<&mut Vec<[f64; 4]>>| -> Vec<f64> {
        let sigma = p[2];
        let contrast = p[4] - p[3];
        let mut res = Vec::with_capacity(profiles.len() * (nsteps + 1));
        let mut rows = rows;
        for pr in &profiles {
            let dk = darkness(pr, sigma);
            let shift = p[0] + p[1] * (pr.along - 0.5 * len);
            for (j, v) in pr.values.iter().enumerate() {
                let dd = -inner + j as f64 * step - shift;
                let (mut sum, mut d_dd) = (0.0, 0.0);
                let want_rows = rows.is_some();
                // Boundaries at each depth: the edge itself, then a cell further in each.
                let upper = (-dd) / sigma;
                let (mut cu, mut pu) =
                    (phi_cdf(upper), if want_rows { phi_pdf(upper) } else { 0.0 });
                for (depth, &dark) in dk.iter().enumerate() {
                    let lower = (-((depth + 1) as f64) * w - dd) / sigma;
                    let cl = phi_cdf(lower);
                    sum += dark * (cu - cl);
                    if want_rows {
                        let pl = phi_pdf(lower);
                        d_dd += dark * (-pu + pl) / sigma;
                        pu = pl;
                    }
                    cu = cl;
                }
                res.push(p[4] - contrast * sum - v);
                if let Some(r) = rows.as_deref_mut() {
                    // ∂/∂offset = contrast·d_dd (dd = s − offset − slope·x).
                    let along = pr.along - 0.5 * len;
                    r.push([contrast * d_dd, contrast * d_dd * along, sum, 1.0 - sum]);
                }
            }
        }
        res
    };
    let mut p = [0.0, 0.0, 0.8, levels[0], levels[1]];
    let cost = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let mut r0 = eval(&p, None);
    let mut current = cost(&r0);
    let mut lambda = 1e-3;
    for _ in 0..10 {
        let mut rows = Vec::with_capacity(r0.len());
        let r = eval(&p, Some(&mut rows));
        let h = 1e-3;
        let mut ps = p;
        ps[2] += h;
        let rs = eval(&ps, None);
        let mut jtj = nalgebra::Matrix5::<f64>::zeros();
        let mut jtr = nalgebra::Vector5::<f64>::zeros();
        for (i, row) in rows.iter().enumerate() {
            let g = nalgebra::Vector5::new(row[0], row[1], (rs[i] - r[i]) / h, row[2], row[3]);
            jtj += g * g.transpose();
            jtr += g * r[i];
        }
        let mut accepted = false;
        for _ in 0..6 {
            let mut damped = jtj;
            for i in 0..5 {
                damped[(i, i)] += lambda * jtj[(i, i)].max(1e-9);
            }
            let Some(delta) = damped.lu().solve(&(-jtr)) else {
                break;
            };
            let mut t = p;
            for i in 0..5 {
                t[i] += delta[i];
            }
            t[2] = t[2].clamp(0.25, 3.0);
            let rt = eval(&t, None);
            let c = cost(&rt);
            if c.is_finite() && c < current {
                let settled = (t[0] - p[0]).abs() + (t[1] - p[1]).abs() * len < 2e-3;
                (p, r0, current) = (t, rt, c);
                lambda = (lambda * 0.3).max(1e-7);
                accepted = !settled;
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    // A model that fits: residual within 12 % of the contrast (sensor noise and perspective
    // across the cells leave 2–6 %; motion blur, occlusion or glare far more), the edge within
    // half a cell.
    let rms = (current / r0.len() as f64).sqrt();
    let contrast = p[4] - p[3];
    if !(contrast >= MIN_CONTRAST_DN
        && rms < 0.12 * contrast
        && p[0].abs() < 0.5 * w
        && (p[1] * len).abs() < w)
    {
        return None;
    }
    let pts: Vec<([f64; 2], f64)> = (0..=8)
        .filter_map(|i| {
            let along = len * (0.1 + 0.8 * i as f64 / 8.0);
            let off = p[0] + p[1] * (along - 0.5 * len);
            let q = [
                a[0] + along * u[0] + off * n[0],
                a[1] + along * u[1] + off * n[1],
            ];
            match lens {
                Some(mdl) => {
                    let x = mdl.undistort(q)?;
                    Some((
                        [x[0] * mdl.fx_px + mdl.cx_px, x[1] * mdl.fy_px + mdl.cy_px],
                        1.0,
                    ))
                }
                None => Some((q, 1.0)),
            }
        })
        .collect();
    (pts.len() >= 5).then(|| tls(&pts)).flatten()
}

/// Where the profile (dark inside first, sampled every `step` px over ±`half`) crosses half-way
/// between its dark and bright ends, px from the middle, and its contrast; `None` for too little
/// contrast or no crossing within the window.
fn crossing(profile: &[f64], half: f64, step: f64) -> Option<(f64, f64)> {
    let m = profile.len();
    let dark = (profile[0] + profile[1]) / 2.0;
    let bright = (profile[m - 1] + profile[m - 2]) / 2.0;
    let contrast = bright - dark;
    if contrast < MIN_CONTRAST_DN {
        return None;
    }
    // The half-way crossing nearest the window's middle: unbiased for any symmetric blur.
    // (For an edge sharper than a pixel the interpolated profile is lopsided and the crossing
    // can be ~0.1 px off; real optics blur more than that. An area-based estimate fixes that
    // case but is worse on oblique, blurred edges, so it is not used.)
    let thr = 0.5 * (dark + bright);
    let mut best: Option<f64> = None;
    for k in 0..m - 1 {
        let (v0, v1) = (profile[k], profile[k + 1]);
        if (v0 - thr) * (v1 - thr) <= 0.0 && v1 != v0 {
            let s = -half + (k as f64 + (thr - v0) / (v1 - v0)) * step;
            if best.is_none_or(|b: f64| s.abs() < b.abs()) {
                best = Some(s);
            }
        }
    }
    let s = best?;
    (-half..=half).contains(&s).then_some((s, contrast))
}

/// [`tls`], then once more without the points far off that first fit (a bit edge, a glint).
fn tls_rejecting_outliers(pts: &[([f64; 2], f64)]) -> Option<Line> {
    let line = tls(pts)?;
    let mut res: Vec<f64> = pts
        .iter()
        .map(|(p, _)| ((p[0] - line.p[0]) * line.n[0] + (p[1] - line.p[1]) * line.n[1]).abs())
        .collect();
    let mut sorted = res.clone();
    sorted.sort_by(f64::total_cmp);
    let cut = (3.0 * sorted[sorted.len() / 2]).max(0.05);
    let kept: Vec<([f64; 2], f64)> = pts
        .iter()
        .zip(res.drain(..))
        .filter(|(_, r)| *r <= cut)
        .map(|(p, _)| *p)
        .collect();
    if kept.len() < 5 {
        return Some(line);
    }
    tls(&kept)
}

/// Weighted total least squares line.
fn tls(pts: &[([f64; 2], f64)]) -> Option<Line> {
    let wsum: f64 = pts.iter().map(|(_, w)| w).sum();
    if wsum <= 0.0 {
        return None;
    }
    let mx = pts.iter().map(|(p, w)| w * p[0]).sum::<f64>() / wsum;
    let my = pts.iter().map(|(p, w)| w * p[1]).sum::<f64>() / wsum;
    let (mut cxx, mut cxy, mut cyy) = (0.0, 0.0, 0.0);
    for (p, w) in pts {
        let (dx, dy) = (p[0] - mx, p[1] - my);
        cxx += w * dx * dx;
        cxy += w * dx * dy;
        cyy += w * dy * dy;
    }
    // Normal = eigenvector of the smaller eigenvalue of the scatter matrix.
    let theta = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    let n = [-theta.sin(), theta.cos()];
    (n[0].is_finite() && n[1].is_finite()).then_some(Line { p: [mx, my], n })
}

fn intersect(l1: &Line, l2: &Line) -> Option<[f64; 2]> {
    // n1·x = n1·p1, n2·x = n2·p2.
    let (a, b) = (l1.n, l2.n);
    let det = a[0] * b[1] - a[1] * b[0];
    if det.abs() < 1e-6 {
        return None;
    }
    let c1 = a[0] * l1.p[0] + a[1] * l1.p[1];
    let c2 = b[0] * l2.p[0] + b[1] * l2.p[1];
    Some([(c1 * b[1] - a[1] * c2) / det, (a[0] * c2 - c1 * b[0]) / det])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A dark square on white, anti-aliased by 16×16 supersampling, then a [1 2 1]² blur (a
    /// little optics, as every real image has).
    fn square(w: usize, h: usize, c: [[f64; 2]; 4]) -> Vec<u8> {
        let inside = |x: f64, y: f64| {
            (0..4).all(|i| {
                let (a, b) = (c[i], c[(i + 1) % 4]);
                (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0]) <= 0.0
            })
        };
        let mut sharp = vec![0f64; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut k = 0;
                for sy in 0..16 {
                    for sx in 0..16 {
                        let px = x as f64 - 0.5 + (sx as f64 + 0.5) / 16.0;
                        let py = y as f64 - 0.5 + (sy as f64 + 0.5) / 16.0;
                        k += inside(px, py) as u32;
                    }
                }
                sharp[y * w + x] = 220.0 - 200.0 * k as f64 / 256.0;
            }
        }
        let mut img = vec![0u8; w * h];
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let mut acc = 0.0;
                for (dy, wy) in [(-1i32, 1.0), (0, 2.0), (1, 1.0)] {
                    for (dx, wx) in [(-1i32, 1.0), (0, 2.0), (1, 1.0)] {
                        acc += wy
                            * wx
                            * sharp[(y as i32 + dy) as usize * w + (x as i32 + dx) as usize];
                    }
                }
                img[y * w + x] = (acc / 16.0).round() as u8;
            }
        }
        img
    }

    #[test]
    fn moves_rough_corners_onto_the_true_ones() {
        // Canonical order on screen: BL, BR, TR, TL (y down), which winds so that the cross
        // product test above means "inside".
        let truth = [[20.3, 61.7], [63.1, 58.2], [60.6, 18.4], [17.9, 21.1]];
        let img = square(80, 80, truth);
        let mut c = truth.map(|p| [p[0] + 0.6, p[1] - 0.5]);
        assert!(refine_corners(&img, 80, 80, &mut c, None));
        let errs: Vec<f64> = (0..4).map(|k| dist(c[k], truth[k])).collect();
        assert!(
            errs.iter().all(|e| *e < 0.08),
            "{c:?} vs {truth:?}: {errs:?}"
        );
    }

    /// A 36h11 tag (its real cells) of `side_px` black square, axis-aligned at `origin`, on a
    /// white panel: 8×8 supersampled, then a Gaussian blur of `sigma_px`. Returns the image and
    /// the true corners (canonical order on screen: BL, BR, TR, TL with y down).
    fn tag_image(
        w: usize,
        side_px: f64,
        origin: [f64; 2],
        sigma_px: f64,
        pattern: &Pattern,
    ) -> (Vec<u8>, [[f64; 2]; 4]) {
        let cell = side_px / BORDER_CELLS as f64;
        let x0 = origin[0] - cell; // left edge of the 10×10 image
        let y0 = origin[1] - cell;
        let radiance = |x: f64, y: f64| {
            let (c, r) = (((x - x0) / cell).floor(), ((y - y0) / cell).floor());
            if c < 0.0 || r < 0.0 || c >= TOTAL_CELLS as f64 || r >= TOTAL_CELLS as f64 {
                return 0.85;
            }
            if pattern[r as usize][c as usize] {
                0.85
            } else {
                0.06
            }
        };
        let mut sharp = vec![0f64; w * w];
        for y in 0..w {
            for x in 0..w {
                let mut acc = 0.0;
                for sy in 0..8 {
                    for sx in 0..8 {
                        acc += radiance(
                            x as f64 - 0.5 + (sx as f64 + 0.5) / 8.0,
                            y as f64 - 0.5 + (sy as f64 + 0.5) / 8.0,
                        );
                    }
                }
                sharp[y * w + x] = acc / 64.0;
            }
        }
        let rad = (3.0 * sigma_px).ceil() as i64;
        let k: Vec<f64> = (-rad..=rad)
            .map(|i| (-(i as f64).powi(2) / (2.0 * sigma_px * sigma_px)).exp())
            .collect();
        let ks: f64 = k.iter().sum();
        let blur = |src: &[f64], dx: i64, dy: i64| -> Vec<f64> {
            let mut out = vec![0.0; w * w];
            for y in 0..w as i64 {
                for x in 0..w as i64 {
                    let mut acc = 0.0;
                    for (i, kv) in k.iter().enumerate() {
                        let o = i as i64 - rad;
                        let (xx, yy) = (
                            (x + o * dx).clamp(0, w as i64 - 1),
                            (y + o * dy).clamp(0, w as i64 - 1),
                        );
                        acc += kv * src[(yy * w as i64 + xx) as usize];
                    }
                    out[(y * w as i64 + x) as usize] = acc / ks;
                }
            }
            out
        };
        let img = blur(&blur(&sharp, 1, 0), 0, 1);
        let (l, t, r, b) = (
            origin[0],
            origin[1],
            origin[0] + side_px,
            origin[1] + side_px,
        );
        (
            img.iter().map(|v| (v * 255.0).round() as u8).collect(),
            [[l, b], [r, b], [r, t], [l, t]],
        )
    }

    fn size_error(c: &[[f64; 2]; 4], truth: &[[f64; 2]; 4]) -> f64 {
        let centre = |p: &[[f64; 2]; 4]| {
            [
                p.iter().map(|q| q[0]).sum::<f64>() / 4.0,
                p.iter().map(|q| q[1]).sum::<f64>() / 4.0,
            ]
        };
        let ct = centre(truth);
        (0..4)
            .map(|k| dist(c[k], ct) / dist(truth[k], ct) - 1.0)
            .sum::<f64>()
            / 4.0
    }

    /// On exact renders of real tag cells (no simulator): the threshold estimator alone reads
    /// tags of 12–16 px 0.35–0.8 % large (blur keeps the one-cell black border from reaching
    /// black, so a half-way threshold sits outside the edge), right from 30 px; the blurred-cell
    /// model takes small tags to within 0.15 % and their corners to within 0.15 px.
    #[test]
    fn small_tags_keep_their_size_with_the_cell_model() {
        for id in [0u16, 3, 17] {
            let pattern = crate::camera::family::pattern(id).unwrap();
            for (side, sigma) in [
                (12.0, 0.6),
                (12.0, 1.0),
                (16.0, 0.8),
                (30.0, 0.8),
                (60.0, 1.0),
            ] {
                let (img, truth) = tag_image(96, side, [30.3, 31.7], sigma, &pattern);
                let start = truth.map(|p| [p[0] + 0.3, p[1] - 0.2]);
                let (mut c, mut m) = (start, start);
                assert!(refine_corners(&img, 96, 96, &mut c, None));
                assert!(refine_tag_corners(
                    &img,
                    96,
                    96,
                    &mut m,
                    None,
                    Some(&pattern),
                    24.0
                ));
                let (e, em) = (size_error(&c, &truth), size_error(&m, &truth));
                let worst =
                    |q: &[[f64; 2]; 4]| (0..4).map(|k| dist(q[k], truth[k])).fold(0.0, f64::max);
                println!(
                    "id {id} side {side} px σ {sigma}: threshold {:+.3} % (corners ≤ {:.3} px), cell model {:+.3} % (≤ {:.3} px)",
                    100.0 * e,
                    worst(&c),
                    100.0 * em,
                    worst(&m)
                );
                if side < 20.0 {
                    assert!(e > 0.003 && e < 0.01, "{e}");
                    assert!(em.abs() < 0.0015 && worst(&m) < 0.15, "{em} {m:?}");
                } else {
                    assert!(e.abs() < 0.0015, "{e}");
                    assert!(em.abs() < 0.0015, "{em}");
                }
            }
        }
    }

    #[test]
    fn refuses_what_it_cannot_see() {
        let img = vec![128u8; 64 * 64];
        let mut c = [[10.0, 50.0], [50.0, 50.0], [50.0, 10.0], [10.0, 10.0]];
        let before = c;
        assert!(!refine_corners(&img, 64, 64, &mut c, None));
        assert_eq!(c, before);
    }
}
