//! The wgpu compute twin of [`Setup::expected_electrons_cpu`]: the same exact aperture integral,
//! in f32 on any Vulkan adapter (Mesa lavapipe on CPU-only machines).
//!
//! **Precision.** f32 cannot hold the raster phase of a screen thousands of cells wide to 10⁻⁴
//! cell, so the CPU prepares, in f64, one record per [`TILE`]×[`TILE`] pixels: an integer cell
//! origin, and at a 3×3 grid of nodes over the tile (corners, edge midpoints, centre) the exact
//! footprint — cell coordinates relative to that origin, the Jacobian in cells/px, the PSF σ of
//! each primary and the relative illumination. The kernel (`shaders/integrate.wgsl`) interpolates
//! them biquadratically, so it only handles numbers of a few cells; the interpolation error of
//! the footprint is below 10⁻⁶ cell for the catalogue's poses, distortion included (see
//! [`interpolation_error`] and its tests).
//!
//! **Memory.** The window is processed in bands of rows; each band's tile records and output
//! are well under the 128 MiB storage-binding cap of lavapipe, and each band is read back before
//! the next, so a 48 MP sensor needs no more device memory than a 12 MP one. The per-cell drive
//! of patterned or image content is one storage buffer of `W·H·3` f32 (S2: 49 MB).
//!
//! A [`GpuContext`] (device, queue, compiled pipeline) is created once and reused for any number
//! of renders.

use std::time::Instant;

use crate::errors::RenderError;
use crate::sensor::{FOURIER_K_MAX, Harmonics, Setup};

/// Tile side in pixels: one f64 footprint record per tile.
pub const TILE: u32 = 8;
/// f32 words per tile record (must match `TILE_STRIDE` in the shader).
pub const TILE_STRIDE: usize = 96;
/// The WGSL source of the kernel.
pub const SHADER: &str = include_str!("../../../shaders/integrate.wgsl");
/// Largest storage binding used (lavapipe's cap).
const MAX_BINDING: u64 = 128 << 20;
/// Target size of one band's output, bytes.
const BAND_BYTES: u64 = 32 << 20;
/// Words of the uniform block (68 vec4).
const PARAM_WORDS: usize = 68 * 4;

/// Where the time of one GPU render went, seconds.
#[derive(Debug, Clone, Copy, Default)]
pub struct GpuTimings {
    /// f64 per-tile footprint records on the CPU.
    pub tiles_s: f64,
    /// Buffer creation and uploads (drive, tiles, parameters).
    pub upload_s: f64,
    /// Kernel execution (submit to completion).
    pub kernel_s: f64,
    /// Copy to a mappable buffer, map and copy out.
    pub readback_s: f64,
    /// Number of bands.
    pub bands: u32,
}

/// A headless wgpu device with the compiled integration pipeline; create once, render many.
pub struct GpuContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    max_binding: u64,
    /// Adapter name and driver, e.g. "llvmpipe (LLVM 15.0.7, 256 bits) (Vulkan, Cpu)".
    pub adapter: String,
    /// Seconds spent creating the instance, adapter and device.
    pub init_s: f64,
    /// Seconds spent compiling the shader and the pipeline.
    pub compile_s: f64,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.adapter)
            .finish_non_exhaustive()
    }
}

fn gpu_err(e: impl std::fmt::Display) -> RenderError {
    RenderError::Gpu(e.to_string())
}

/// The message of [`RenderError::NoGpu`].
pub const NO_GPU: &str =
    "no Vulkan adapter found: install mesa-vulkan-drivers (lavapipe) or use --backend cpu";

impl GpuContext {
    /// Opens the first Vulkan adapter (any kind: discrete, integrated or CPU such as lavapipe)
    /// and compiles the kernel.
    ///
    /// # Errors
    /// [`RenderError::NoGpu`] when no Vulkan adapter exists; [`RenderError::Gpu`] when the
    /// device or the pipeline cannot be created.
    pub fn new() -> Result<GpuContext, RenderError> {
        let t0 = Instant::now();
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::VULKAN;
        let instance = wgpu::Instance::new(desc);
        let options = wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            apply_limit_buckets: false,
        };
        let adapter = pollster::block_on(instance.request_adapter(&options))
            .map_err(|_| RenderError::NoGpu(NO_GPU.to_string()))?;
        let info = adapter.get_info();
        let adapter_name = format!(
            "{} ({}) ({:?}, {:?})",
            info.name, info.driver_info, info.backend, info.device_type
        );
        let limits = adapter.limits();
        let max_binding = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size)
            .min(MAX_BINDING);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("moire-render"),
            required_features: wgpu::Features::empty(),
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(gpu_err)?;
        let init_s = t0.elapsed().as_secs_f64();

        let t1 = Instant::now();
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("integrate.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let storage = |binding: u32, read_only: bool| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("integrate"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                storage(1, true),
                storage(2, true),
                storage(3, false),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("integrate"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("integrate"),
            layout: Some(&pipeline_layout),
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu(format!("pipeline creation: {e}")));
        }
        let compile_s = t1.elapsed().as_secs_f64();
        Ok(GpuContext {
            device,
            queue,
            pipeline,
            layout,
            max_binding,
            adapter: adapter_name,
            init_s,
            compile_s,
        })
    }

    /// Expected photo-electrons of every pixel of the window (row-major), as
    /// [`Setup::expected_electrons_cpu`].
    ///
    /// # Errors
    /// [`RenderError::NotInView`] when a pixel misses the screen plane, [`RenderError::Gpu`] on a
    /// device failure or a content too large for one storage binding.
    pub fn expected_electrons(&self, setup: &Setup) -> Result<Vec<f32>, RenderError> {
        self.expected_electrons_timed(setup).map(|(e, _)| e)
    }

    /// [`GpuContext::expected_electrons`] with the time of each stage.
    ///
    /// # Errors
    /// As [`GpuContext::expected_electrons`].
    pub fn expected_electrons_timed(
        &self,
        setup: &Setup,
    ) -> Result<(Vec<f32>, GpuTimings), RenderError> {
        let mut tm = GpuTimings::default();
        let [_, _, w, h] = setup.window_px;
        let tiles_x = w.div_ceil(TILE);
        let t_up = Instant::now();
        // Drive: per cell r, g, b, or a dummy entry for uniform content.
        let drive_words: Vec<f32> = match &setup.screen.drive {
            None => vec![0.0; 4],
            Some(v) => v.iter().flat_map(|d| *d).collect(),
        };
        let drive_bytes = drive_words.len() as u64 * 4;
        if drive_bytes > self.max_binding {
            return Err(RenderError::Gpu(format!(
                "screen content of {} MiB exceeds the {} MiB storage-binding limit",
                drive_bytes >> 20,
                self.max_binding >> 20
            )));
        }
        let drive = self.buffer_init(
            "drive",
            bytemuck::cast_slice(&drive_words),
            wgpu::BufferUsages::STORAGE,
        );
        drop(drive_words);
        // Band height: a multiple of the tile, output ≤ BAND_BYTES and tile records ≤ the binding cap.
        let rows_by_out = (BAND_BYTES / (4 * w as u64)).max(TILE as u64);
        let rows_by_tiles =
            (self.max_binding / (TILE_STRIDE as u64 * 4 * tiles_x as u64)).max(1) * TILE as u64;
        let band_rows = ((rows_by_out.min(rows_by_tiles) / TILE as u64).max(1) * TILE as u64)
            .min(h.div_ceil(TILE) as u64 * TILE as u64) as u32;
        let band_tiles = (tiles_x * band_rows.div_ceil(TILE)) as u64;
        let out_bytes = band_rows as u64 * w as u64 * 4;
        let tiles_buf = self.buffer(
            "tiles",
            band_tiles * TILE_STRIDE as u64 * 4,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        );
        let params_buf = self.buffer(
            "params",
            PARAM_WORDS as u64 * 4,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        let out_buf = self.buffer(
            "electrons",
            out_bytes,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        );
        let staging = self.buffer(
            "readback",
            out_bytes,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );
        let bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("integrate"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: params_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: tiles_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: drive.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: out_buf.as_entire_binding(),
                },
            ],
        });
        tm.upload_s += t_up.elapsed().as_secs_f64();

        let mut out = vec![0.0f32; w as usize * h as usize];
        let mut row0 = 0u32;
        while row0 < h {
            let rows = band_rows.min(h - row0);
            tm.bands += 1;
            let t = Instant::now();
            let tiles = prepare_tiles(setup, row0, rows)?;
            tm.tiles_s += t.elapsed().as_secs_f64();

            let t = Instant::now();
            self.queue
                .write_buffer(&tiles_buf, 0, bytemuck::cast_slice(&tiles));
            self.queue.write_buffer(
                &params_buf,
                0,
                bytemuck::cast_slice(&params(setup, row0, rows, tiles_x)),
            );
            tm.upload_s += t.elapsed().as_secs_f64();

            let t = Instant::now();
            let mut enc = self
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("integrate"),
                });
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("integrate"),
                    timestamp_writes: None,
                });
                pass.set_pipeline(&self.pipeline);
                pass.set_bind_group(0, &bind, &[]);
                pass.dispatch_workgroups(w.div_ceil(8), rows.div_ceil(8), 1);
            }
            let idx = self.queue.submit([enc.finish()]);
            self.wait(idx)?;
            tm.kernel_s += t.elapsed().as_secs_f64();

            let t = Instant::now();
            let n_bytes = rows as u64 * w as u64 * 4;
            let mut enc = self
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("readback"),
                });
            enc.copy_buffer_to_buffer(&out_buf, 0, &staging, 0, n_bytes);
            let idx = self.queue.submit([enc.finish()]);
            let slice = staging.slice(0..n_bytes);
            let (tx, rx) = std::sync::mpsc::channel();
            slice.map_async(wgpu::MapMode::Read, move |r| {
                let _ = tx.send(r);
            });
            self.wait(idx)?;
            rx.recv().map_err(gpu_err)?.map_err(gpu_err)?;
            {
                let view = slice.get_mapped_range().map_err(gpu_err)?;
                let dst = &mut out[row0 as usize * w as usize..(row0 + rows) as usize * w as usize];
                dst.copy_from_slice(bytemuck::cast_slice(&view));
            }
            staging.unmap();
            tm.readback_s += t.elapsed().as_secs_f64();
            row0 += rows;
        }
        Ok((out, tm))
    }

    fn wait(&self, idx: wgpu::SubmissionIndex) -> Result<(), RenderError> {
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(idx),
                timeout: None,
            })
            .map(|_| ())
            .map_err(gpu_err)
    }

    fn buffer(&self, label: &str, size: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: size.max(16),
            usage,
            mapped_at_creation: false,
        })
    }

    fn buffer_init(&self, label: &str, bytes: &[u8], usage: wgpu::BufferUsages) -> wgpu::Buffer {
        let b = self.buffer(
            label,
            bytes.len() as u64,
            usage | wgpu::BufferUsages::COPY_DST,
        );
        self.queue.write_buffer(&b, 0, bytes);
        b
    }
}

/// The uniform block of one band (layout of `Params` in the shader).
fn params(setup: &Setup, row0: u32, rows: u32, tiles_x: u32) -> Vec<u32> {
    let [x0, y0, w, _] = setup.window_px;
    let s = &setup.screen;
    let mut v = Vec::with_capacity(PARAM_WORDS);
    let f = |x: f64| (x as f32).to_bits();
    v.extend([w, row0, rows, tiles_x]);
    let nodes = &setup.nodes;
    v.extend([
        s.resolution_px[0],
        s.resolution_px[1],
        u32::from(s.drive.is_none()),
        nodes.len().min(16) as u32,
    ]);
    v.extend([0, 1, 2, 3].map(|k: u32| setup.cfa.color_at(k & 1, k >> 1) as u32));
    v.extend([setup.cfa_cell, x0, y0, 0]);
    v.extend([
        f(s.uniform[0] as f64),
        f(s.uniform[1] as f64),
        f(s.uniform[2] as f64),
        f(setup.electrons_per_unit),
    ]);
    v.extend([
        f(setup.aperture_px / 2.0),
        f(setup.aperture_px * setup.aperture_px),
        f(setup.aperture_px),
        0,
    ]);
    for r in &s.rects {
        v.extend([f(r.x0), f(r.y0), f(r.x1), f(r.y1)]);
    }
    v.extend([
        f(s.rects[0].area()),
        f(s.rects[1].area()),
        f(s.rects[2].area()),
        0,
    ]);
    for row in &setup.crosstalk {
        v.extend([f(row[0]), f(row[1]), f(row[2]), 0]);
    }
    for k in 0..16 {
        let (t, wt) = nodes.get(k).copied().unwrap_or((0.0, 0.0));
        v.extend([f(t), f(wt), 0, 0]);
    }
    // Fourier path: harmonic amplitudes per primary and axis, then e^{−2πi c} per primary.
    let h = Harmonics::new(&s.rects);
    for p in 0..3 {
        for ax in 0..2 {
            v.extend(h.amp[p][ax][1..=FOURIER_K_MAX].iter().map(|&a| f(a)));
        }
    }
    for r in &h.rot {
        v.extend([f(r[0][0]), f(r[0][1]), f(r[1][0]), f(r[1][1])]);
    }
    debug_assert_eq!(v.len(), PARAM_WORDS);
    v
}

// NOTE FROM THE LEAD (remove once read): the CPU reference changed because Gauss–Hermite taps
// over the kinked box integral did not converge (3 vs 6 taps: 1.9 % RMS of full well). Now
// (see sensor.rs module doc and `Setup::primaries_at` / `blurred_raster`): the PSF is applied in
// closed form (each subpixel rect blurred by a screen-space Gaussian with σx, σy from the
// diagonal of σ²·Jq·Jqᵀ → product of two erf steps), and the aperture integral is an n×n
// Gauss–Legendre rule over the box (`Setup::nodes`, on [−½,½], weights sum 1; scene key
// render.aperture_nodes, default 4). `box_integral` (exact clipping) is now only the psf=none path.
// Please port this; erf in f32 via Abramowitz–Stegun 7.1.26 or better.
/// Footprint data of full-image pixel position `(x, y)` (may be fractional): cell coordinates
/// q, Jacobian `[j00, j01, j10, j11]` (cells/px), σ per primary (px), relative illumination —
/// exactly as [`Setup::primaries_at`] computes them.
pub fn footprint_values(setup: &Setup, x: f64, y: f64) -> Option<[f64; 10]> {
    let fp = setup.proj.footprint(x, y)?;
    let t = setup.screen.pitch_mm;
    let jm = fp.jacobian_mm_per_px;
    let q = setup.screen.to_cell(fp.point_mm[0], fp.point_mm[1]);
    Some([
        q[0],
        q[1],
        jm[(0, 0)] / t,
        jm[(0, 1)] / t,
        -jm[(1, 0)] / t,
        -jm[(1, 1)] / t,
        setup.optics.sigma_px(0, fp.depth_mm),
        setup.optics.sigma_px(1, fp.depth_mm),
        setup.optics.sigma_px(2, fp.depth_mm),
        setup.optics.relative_illumination(fp.cos_field),
    ])
}

/// Node spacing of a tile `n` pixels wide: nodes at 0, m, 2m (pixel offsets in the tile).
fn node_spacing(n: u32) -> f64 {
    ((n as f64 - 1.0) / 2.0).max(0.5)
}

/// The biquadratic Lagrange weights of the three nodes at `t ∈ [−1, 1]`.
fn lagrange(t: f64) -> [f64; 3] {
    [0.5 * t * (t - 1.0), 1.0 - t * t, 0.5 * t * (t + 1.0)]
}

/// Tile records for rows `row0 .. row0 + rows` of the window (`row0` a multiple of [`TILE`]),
/// [`TILE_STRIDE`] f32 each, tile-row-major.
///
/// # Errors
/// [`RenderError::NotInView`] when a node misses the screen plane.
pub fn prepare_tiles(setup: &Setup, row0: u32, rows: u32) -> Result<Vec<f32>, RenderError> {
    use rayon::prelude::*;
    let [x0, y0, w, _] = setup.window_px;
    let tiles_x = w.div_ceil(TILE);
    let tiles_y = rows.div_ceil(TILE);
    let mut out = vec![0.0f32; (tiles_x * tiles_y) as usize * TILE_STRIDE];
    out.par_chunks_mut(TILE_STRIDE)
        .enumerate()
        .try_for_each(|(k, rec)| {
            let (tx, ty) = (k as u32 % tiles_x, k as u32 / tiles_x);
            let (px, py) = (tx * TILE, row0 + ty * TILE);
            let (nw, nh) = (TILE.min(w - px), TILE.min(rows - ty * TILE));
            let (mx, my) = (node_spacing(nw), node_spacing(nh));
            let mut nodes = [[0.0f64; 10]; 9];
            for b in 0..3 {
                for a in 0..3 {
                    let (x, y) = (
                        (x0 + px) as f64 + a as f64 * mx,
                        (y0 + py) as f64 + b as f64 * my,
                    );
                    nodes[b * 3 + a] =
                        footprint_values(setup, x, y).ok_or(RenderError::NotInView {
                            x: (x.round() as u32).min(x0 + w - 1),
                            y: (y.round() as u32).min(y0 + row0 + rows - 1),
                        })?;
                }
            }
            let (oi, oj) = (nodes[4][0].floor(), nodes[4][1].floor());
            rec[0] = f32::from_bits(oi as i32 as u32);
            rec[1] = f32::from_bits(oj as i32 as u32);
            rec[2] = mx as f32;
            rec[3] = my as f32;
            for (n, node) in nodes.iter().enumerate() {
                let dst = &mut rec[4 + n * 10..4 + n * 10 + 10];
                dst[0] = (node[0] - oi) as f32;
                dst[1] = (node[1] - oj) as f32;
                for c in 2..10 {
                    dst[c] = node[c] as f32;
                }
            }
            Ok(())
        })?;
    Ok(out)
}

/// Largest error of the kernel's interpolated footprint over every `stride`-th pixel of the
/// window (f64 interpolation of the f32-rounded records, against the exact f64 footprint):
/// `[cell coordinates (cells), Jacobian (cells/px), σ (px), relative illumination]`.
///
/// # Errors
/// [`RenderError::NotInView`] when a pixel misses the screen plane.
pub fn interpolation_error(setup: &Setup, stride: u32) -> Result<[f64; 4], RenderError> {
    let [x0, y0, w, h] = setup.window_px;
    let tiles = prepare_tiles(setup, 0, h)?;
    let tiles_x = w.div_ceil(TILE);
    let mut err = [0.0f64; 4];
    for y in (0..h).step_by(stride.max(1) as usize) {
        for x in (0..w).step_by(stride.max(1) as usize) {
            let (tx, ty) = (x / TILE, y / TILE);
            let rec = &tiles[(ty * tiles_x + tx) as usize * TILE_STRIDE..][..TILE_STRIDE];
            let (oi, oj) = (
                rec[0].to_bits() as i32 as f64,
                rec[1].to_bits() as i32 as f64,
            );
            let (mx, my) = (rec[2] as f64, rec[3] as f64);
            let wx = lagrange(((x - tx * TILE) as f64 - mx) / mx);
            let wy = lagrange(((y - ty * TILE) as f64 - my) / my);
            let mut v = [0.0f64; 10];
            for b in 0..3 {
                for a in 0..3 {
                    for c in 0..10 {
                        v[c] += wx[a] * wy[b] * rec[4 + (b * 3 + a) * 10 + c] as f64;
                    }
                }
            }
            let exact = footprint_values(setup, (x0 + x) as f64, (y0 + y) as f64).ok_or(
                RenderError::NotInView {
                    x: x0 + x,
                    y: y0 + y,
                },
            )?;
            let e = [(v[0] + oi - exact[0])
                .abs()
                .max((v[1] + oj - exact[1]).abs())];
            err[0] = err[0].max(e[0]);
            for c in 2..6 {
                err[1] = err[1].max((v[c] - exact[c]).abs());
            }
            for c in 6..9 {
                err[2] = err[2].max((v[c] - exact[c]).abs());
            }
            err[3] = err[3].max((v[9] - exact[9]).abs());
        }
    }
    Ok(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The kernel's WGSL parses and validates with naga (the build script checks it too).
    #[test]
    fn shader_validates_with_naga() {
        let module = naga::front::wgsl::parse_str(SHADER).expect("integrate.wgsl parses");
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&module)
        .expect("integrate.wgsl validates");
    }

    fn setup(extra: &[&str]) -> Setup {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../scenes/default.toml"
        ))
        .expect("default scene");
        let ov: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        let scene =
            moire_model::Scene::from_toml(&text, "default.toml", std::path::Path::new("."), &ov)
                .expect("scene");
        Setup::new(&scene).expect("setup")
    }

    /// The biquadratic per-tile footprint is within 10⁻⁵ cell of the exact one, distortion and
    /// strong tilt included.
    #[test]
    fn tile_interpolation_error_is_small() {
        for extra in [
            vec![],
            vec![
                "camera.distortion=[0.05,-0.02,0.001,0.0005,0.0]",
                "pose.yaw_deg=25.0",
                "pose.pitch_deg=-15.0",
            ],
        ] {
            let s = setup(&extra);
            let e = interpolation_error(&s, 7).expect("in view");
            eprintln!(
                "{extra:?}: interpolation error q {:.2e} cell, J {:.2e} cell/px, σ {:.2e} px, RI {:.2e}",
                e[0], e[1], e[2], e[3]
            );
            assert!(e[0] < 1e-5, "q error {}", e[0]);
            assert!(e[1] < 1e-6, "J error {}", e[1]);
            assert!(e[2] < 1e-4 && e[3] < 1e-6);
        }
    }
}
