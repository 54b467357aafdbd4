//! SVG plots of the reports: line plots (CDFs, error vs distance) and grouped bar charts, in
//! plain SVG readable by any image viewer.

use std::fmt::Write as _;

const COLOURS: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
];

/// An SVG line plot. `series`: (name, points); log-x when `log_x`.
pub fn svg_plot(
    title: &str,
    xlabel: &str,
    ylabel: &str,
    series: &[(String, Vec<(f64, f64)>)],
    log_x: bool,
) -> String {
    let (w, h, l, r, t, b) = (640.0, 400.0, 70.0, 150.0, 30.0, 50.0);
    let pts: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .filter(|p| p.0.is_finite() && p.1.is_finite() && (!log_x || p.0 > 0.0))
        .collect();
    let tx = |x: f64| if log_x { x.log10() } else { x };
    let (mut x0, mut x1) = pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
        (a.0.min(tx(p.0)), a.1.max(tx(p.0)))
    });
    let (mut y0, mut y1) = pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
        (a.0.min(p.1), a.1.max(p.1))
    });
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 < 1e-12 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 < 1e-12 {
        y1 = y0 + 1.0;
    }
    let px = |x: f64| l + (tx(x) - x0) / (x1 - x0) * (w - l - r);
    let py = |y: f64| h - b - (y - y0) / (y1 - y0) * (h - t - b);
    let mut s = svg_frame(title, (w, h), (l, r, t, b));
    for k in 0..=4 {
        let fx = x0 + (x1 - x0) * k as f64 / 4.0;
        let fy = y0 + (y1 - y0) * k as f64 / 4.0;
        let xv = if log_x { 10f64.powf(fx) } else { fx };
        let xp = l + (w - l - r) * k as f64 / 4.0;
        let yp = py(fy);
        let _ = writeln!(
            s,
            "<text x=\"{xp}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
            h - b + 16.0,
            fmt_tick(xv)
        );
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{}</text>",
            l - 4.0,
            yp + 4.0,
            fmt_tick(fy)
        );
        let _ = writeln!(
            s,
            "<line x1=\"{l}\" x2=\"{}\" y1=\"{yp}\" y2=\"{yp}\" stroke=\"#ddd\"/>",
            w - r
        );
    }
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
        (w - r + l) / 2.0,
        h - 12.0,
        esc(xlabel)
    );
    let _ = writeln!(
        s,
        "<text transform=\"translate(16,{}) rotate(-90)\" text-anchor=\"middle\">{}</text>",
        (h - b + t) / 2.0,
        esc(ylabel)
    );
    for (i, (name, p)) in series.iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        let path: Vec<String> = p
            .iter()
            .filter(|q| q.0.is_finite() && q.1.is_finite() && (!log_x || q.0 > 0.0))
            .map(|q| format!("{:.1},{:.1}", px(q.0), py(q.1)))
            .collect();
        if !path.is_empty() {
            let _ = writeln!(
                s,
                "<polyline fill=\"none\" stroke=\"{c}\" stroke-width=\"1.5\" points=\"{}\"/>",
                path.join(" ")
            );
            for q in &path {
                let (a, bb) = q.split_once(',').unwrap_or(("0", "0"));
                let _ = writeln!(s, "<circle cx=\"{a}\" cy=\"{bb}\" r=\"2\" fill=\"{c}\"/>");
            }
        }
        legend_entry(&mut s, w - r, t, i, c, "", name);
    }
    s.push_str("</svg>\n");
    s
}

/// An SVG grouped bar chart: one group per category, one bar per series (`values[i]` for
/// category `i`; non-finite values leave a gap marked `–`). The value axis is logarithmic
/// when `log_y` (errors spanning decades: moiré vs baselines), else linear from 0.
pub fn svg_bars(
    title: &str,
    ylabel: &str,
    categories: &[String],
    series: &[(String, Vec<f64>)],
    log_y: bool,
) -> String {
    let (w, h, l, r, t, b) = (720.0, 420.0, 70.0, 170.0, 30.0, 110.0);
    let vals: Vec<f64> = series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .filter(|v| v.is_finite() && (!log_y || *v > 0.0))
        .collect();
    let ty = |v: f64| if log_y { v.log10() } else { v };
    let (mut y0, mut y1) = vals
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, v| {
            (a.0.min(ty(*v)), a.1.max(ty(*v)))
        });
    if !y0.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    if log_y {
        (y0, y1) = (y0.floor(), y1.ceil().max(y0.floor() + 1.0));
    } else {
        y0 = 0.0;
        if y1 <= 0.0 {
            y1 = 1.0;
        }
        y1 *= 1.05;
    }
    let py = |v: f64| h - b - (ty(v) - y0) / (y1 - y0) * (h - t - b);
    let mut s = svg_frame(title, (w, h), (l, r, t, b));
    let ticks = if log_y { (y1 - y0) as usize } else { 4 };
    for k in 0..=ticks {
        let fy = y0 + (y1 - y0) * k as f64 / ticks.max(1) as f64;
        let v = if log_y { 10f64.powf(fy) } else { fy };
        let yp = py(v);
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{}</text><line x1=\"{l}\" x2=\"{}\" y1=\"{yp}\" y2=\"{yp}\" stroke=\"#ddd\"/>",
            l - 4.0,
            yp + 4.0,
            fmt_tick(v),
            w - r
        );
    }
    let _ = writeln!(
        s,
        "<text transform=\"translate(16,{}) rotate(-90)\" text-anchor=\"middle\">{}</text>",
        (h - b + t) / 2.0,
        esc(ylabel)
    );
    let n_cat = categories.len().max(1) as f64;
    let group = (w - l - r) / n_cat;
    let bar = group * 0.8 / series.len().max(1) as f64;
    for (ci, cat) in categories.iter().enumerate() {
        let gx = l + group * ci as f64 + group * 0.1;
        for (si, (_, v)) in series.iter().enumerate() {
            let x = gx + bar * si as f64;
            match v
                .get(ci)
                .copied()
                .filter(|v| v.is_finite() && (!log_y || *v > 0.0))
            {
                Some(v) => {
                    let top = py(v).clamp(t, h - b);
                    let _ = writeln!(
                        s,
                        "<rect x=\"{x:.1}\" y=\"{top:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{}\"><title>{}</title></rect>",
                        bar * 0.95,
                        (h - b - top).max(0.0),
                        COLOURS[si % COLOURS.len()],
                        fmt_tick(v)
                    );
                }
                None => {
                    let _ = writeln!(
                        s,
                        "<text x=\"{:.1}\" y=\"{}\" text-anchor=\"middle\" fill=\"#888\">–</text>",
                        x + bar / 2.0,
                        h - b - 4.0
                    );
                }
            }
        }
        let cx = gx + group * 0.4;
        let _ = writeln!(
            s,
            "<text transform=\"translate({cx:.1},{}) rotate(35)\" text-anchor=\"start\">{}</text>",
            h - b + 14.0,
            esc(cat)
        );
    }
    for (i, (name, _)) in series.iter().enumerate() {
        let ly = t + 16.0 * (i as f64 + 1.0);
        let _ = writeln!(
            s,
            "<rect x=\"{}\" y=\"{}\" width=\"14\" height=\"10\" fill=\"{}\"/><text x=\"{}\" y=\"{}\">{}</text>",
            w - r + 8.0,
            ly - 6.0,
            COLOURS[i % COLOURS.len()],
            w - r + 28.0,
            ly + 4.0,
            esc(name)
        );
    }
    s.push_str("</svg>\n");
    s
}

/// An SVG document of `size` (px) with a white background, `title` centred over the plot
/// area and the plot area's frame (`margins` = left, right, top, bottom, px); left open.
pub(crate) fn svg_frame(title: &str, size: (f64, f64), margins: (f64, f64, f64, f64)) -> String {
    let (w, h) = size;
    let (l, r, t, b) = margins;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    let _ = writeln!(
        s,
        "<text x=\"{}\" y=\"18\" text-anchor=\"middle\" font-size=\"14\">{}</text>",
        (w - r + l) / 2.0,
        esc(title)
    );
    let _ = writeln!(
        s,
        "<rect x=\"{l}\" y=\"{t}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"black\"/>",
        w - l - r,
        h - t - b
    );
    s
}

/// Legend entry `i` (from the top, 16 px apart below `top`) right of the plot area that ends at
/// `x_right`: a 20 px line in `colour` (`dash`: extra SVG attributes, e.g. a dash array) and
/// its text.
pub(crate) fn legend_entry(
    s: &mut String,
    x_right: f64,
    top: f64,
    i: usize,
    colour: &str,
    dash: &str,
    text: &str,
) {
    let ly = top + 16.0 * (i as f64 + 1.0);
    let _ = writeln!(
        s,
        "<line x1=\"{}\" x2=\"{}\" y1=\"{ly}\" y2=\"{ly}\" stroke=\"{colour}\" stroke-width=\"2\"{dash}/><text x=\"{}\" y=\"{}\">{}</text>",
        x_right + 8.0,
        x_right + 28.0,
        x_right + 32.0,
        ly + 4.0,
        esc(text)
    );
}

pub(crate) fn fmt_tick(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.3}")
    }
}

pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}
