//! Visual targets drawn on the screen for the baselines of the paper's §8.8 (ArUco marker,
//! checkerboard), their bit patterns and their exact geometry in the screen frame (mm, Z = 0),
//! which `truth.json` records so a baseline detector can be scored.

use serde::{Deserialize, Serialize};

/// OpenCV's `DICT_4X4_50`, markers 0–7: the rotation-0 bytes of `DICT_4X4_1000_BYTES` in
/// OpenCV's `modules/objdetect/src/aruco/predefined_dictionaries.hpp` (`DICT_4X4_50` is its first
/// 50 entries). Two bytes per marker hold the 4×4 inner bits row by row, most significant bit
/// first; bit 1 = white.
pub const ARUCO_4X4_50: [[u8; 2]; 8] = [
    [181, 50],
    [15, 154],
    [51, 45],
    [153, 70],
    [84, 158],
    [121, 205],
    [158, 46],
    [196, 242],
];

/// Modules along one side of a 4×4 ArUco marker including its one-module black border.
pub const ARUCO_MODULES: u32 = 6;

/// Whether module `(col, row)` (0–5, row 0 at the top) of 4×4 marker `id` is white. The
/// border (row or column 0 or 5) is black.
pub fn aruco_module_white(id: u32, col: u32, row: u32) -> bool {
    if col == 0 || row == 0 || col >= ARUCO_MODULES - 1 || row >= ARUCO_MODULES - 1 {
        return false;
    }
    let bytes = ARUCO_4X4_50[id as usize % ARUCO_4X4_50.len()];
    let bits = u16::from_be_bytes(bytes);
    let k = (row - 1) * 4 + (col - 1);
    (bits >> (15 - k)) & 1 == 1
}

/// Placement of an ArUco marker on a screen: centred, `module_px` screen pixels per module.
/// Returns the top-left screen pixel `(i0, j0)` of the marker (its border included).
pub fn aruco_origin_px(resolution_px: [u32; 2], module_px: u32) -> (i64, i64) {
    let side = (ARUCO_MODULES * module_px) as i64;
    (
        (resolution_px[0] as i64 - side) / 2,
        (resolution_px[1] as i64 - side) / 2,
    )
}

/// Screen-frame point (mm, Z = 0) of the screen-pixel-grid corner `(i, j)` (column `i` from the
/// left, row `j` from the top), for pitch `pitch_mm` and resolution `W × H`.
pub fn grid_point_mm(i: f64, j: f64, pitch_mm: f64, resolution_px: [u32; 2]) -> [f64; 3] {
    [
        (i - resolution_px[0] as f64 / 2.0) * pitch_mm,
        (resolution_px[1] as f64 / 2.0 - j) * pitch_mm,
        0.0,
    ]
}

/// Ground truth of an ArUco marker shown on the screen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArucoTruth {
    /// Dictionary name as OpenCV spells it.
    pub dictionary: String,
    /// Marker id in that dictionary.
    pub id: u32,
    /// Side of the marker (outer edge of its black border), mm.
    pub side_mm: f64,
    /// Outer corners in the screen frame (mm, Z = 0), in OpenCV's order: top-left, top-right,
    /// bottom-right, bottom-left as displayed.
    pub corners_mm: [[f64; 3]; 4],
}

impl ArucoTruth {
    /// The marker geometry for a screen of `pitch_mm`, `resolution_px`.
    pub fn new(id: u32, module_px: u32, pitch_mm: f64, resolution_px: [u32; 2]) -> ArucoTruth {
        let (i0, j0) = aruco_origin_px(resolution_px, module_px);
        let s = (ARUCO_MODULES * module_px) as f64;
        let (i0, j0) = (i0 as f64, j0 as f64);
        let p = |i: f64, j: f64| grid_point_mm(i, j, pitch_mm, resolution_px);
        ArucoTruth {
            dictionary: "DICT_4X4_50".into(),
            id,
            side_mm: s * pitch_mm,
            corners_mm: [p(i0, j0), p(i0 + s, j0), p(i0 + s, j0 + s), p(i0, j0 + s)],
        }
    }
}

/// Ground truth of the full-screen checkerboard (`checkerboard:N`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckerboardTruth {
    /// Side of one square, mm.
    pub square_mm: f64,
    /// Inner corners `[columns, rows]` (OpenCV's `patternSize`).
    pub pattern_size: [u32; 2],
    /// Inner corners in the screen frame (mm, Z = 0), row by row from the top-left.
    pub corners_mm: Vec<[f64; 3]>,
}

impl CheckerboardTruth {
    /// The board of squares of `square_px` screen pixels starting at the top-left pixel.
    pub fn new(square_px: u32, pitch_mm: f64, resolution_px: [u32; 2]) -> CheckerboardTruth {
        let n = square_px.max(1);
        // Inner corners at multiples of n strictly inside the active area.
        let cols = (resolution_px[0] - 1) / n;
        let rows = (resolution_px[1] - 1) / n;
        let mut corners_mm = Vec::with_capacity((cols * rows) as usize);
        for r in 1..=rows {
            for c in 1..=cols {
                corners_mm.push(grid_point_mm(
                    (c * n) as f64,
                    (r * n) as f64,
                    pitch_mm,
                    resolution_px,
                ));
            }
        }
        CheckerboardTruth {
            square_mm: n as f64 * pitch_mm,
            pattern_size: [cols, rows],
            corners_mm,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marker_bits_match_the_dictionary_and_its_rotation() {
        // Marker 0: 1011 / 0101 / 0011 / 0010.
        let rows: Vec<String> = (1..5)
            .map(|r| {
                (1..5)
                    .map(|c| {
                        if aruco_module_white(0, c, r) {
                            '1'
                        } else {
                            '0'
                        }
                    })
                    .collect()
            })
            .collect();
        assert_eq!(rows, ["1011", "0101", "0011", "0010"]);
        // OpenCV stores rotation 1 (90° anticlockwise) of marker 0 as {235, 72}.
        let mut bits = 0u16;
        for r in 0..4 {
            for c in 0..4 {
                // Anticlockwise: new (r, c) = old (c, 3 − r).
                let w = aruco_module_white(0, 3 - r + 1, c + 1);
                bits = (bits << 1) | w as u16;
            }
        }
        assert_eq!(bits.to_be_bytes(), [235, 72]);
        assert!(!aruco_module_white(3, 0, 2) && !aruco_module_white(3, 5, 5));
    }

    #[test]
    fn target_geometry_is_centred_and_ordered() {
        let a = ArucoTruth::new(1, 10, 0.2, [100, 80]);
        // 60 px marker centred on 100×80: pixels 20..80 × 10..70.
        assert_eq!(a.corners_mm[0], [-6.0, 6.0, 0.0]);
        assert_eq!(a.corners_mm[2], [6.0, -6.0, 0.0]);
        let b = CheckerboardTruth::new(16, 0.1, [64, 40]);
        assert_eq!(b.pattern_size, [3, 2]);
        assert_eq!(b.corners_mm[0], grid_point_mm(16.0, 16.0, 0.1, [64, 40]));
    }
}
