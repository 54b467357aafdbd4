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
//! **Specialisation.** Lavapipe (Mesa's CPU Vulkan driver) runs every branch of a shader for
//! every pixel under a lane mask, taken or not, so one kernel holding the Fourier fast path, the
//! erf fallback, the patterned-content paths and the exact box integral costs every pixel all of
//! them. The CPU therefore classifies every tile in f64 with conservative margins ([`TileClass`]):
//! *zero* (every blur and aperture reach off the screen: the output is exactly 0, cleared without
//! a dispatch), *Fourier* (every primary separable with both axes on the Fourier series) or
//! *general*; each class is dispatched from its list of tile indices with its own pipeline, built
//! from `shaders/integrate.wgsl` with pipeline-overridable constants ([`Variant`]) so the dead
//! paths are compiled out. Pipelines are built on first use and cached in the [`GpuContext`].
//!
//! A [`GpuContext`] (device, queue, shader module, pipeline cache) is created once and reused
//! for any number of renders.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::Instant;

use crate::aperture::{FAST_REACH_SIGMAS, FOURIER_K_MAX, Harmonics, footprint_values};
use crate::errors::RenderError;
use crate::sensor::Setup;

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
/// Workgroups per row of a tile-list dispatch (`LIST_STRIDE` in the shader).
const LIST_STRIDE: u32 = 32768;

/// The class of one tile, decided on the CPU from its f64 footprint nodes with margins, so that
/// every pixel of the tile takes the class's paths in the general kernel too.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TileClass {
    /// Every primary's blur (or aperture) reach lies off the screen along some axis: the
    /// output is exactly 0 on every backend.
    Zero,
    /// Every primary has σ > 0, locally one drive value over its reach, both axes inside the
    /// screen and within the Fourier path's harmonics.
    Fourier,
    /// Anything else (screen border, patterned content, tiny σ, no PSF).
    General,
}

/// One specialisation of the kernel (its pipeline-overridable constants).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Variant {
    /// Only the Fourier path (tiles of [`TileClass::Fourier`]).
    pub fourier_only: bool,
    /// Uniform content (no drive buffer reads).
    pub uniform: bool,
    /// Some pixel has σ > 0 (the PSF paths are compiled in).
    pub psf: bool,
    /// Some pixel has σ ≤ 0 (the exact box integral is compiled in).
    pub boxed: bool,
    /// Gauss–Legendre nodes per axis.
    pub nodes: u32,
    /// The camera moves: the exposure's time rule around the pixel (`P.motion`).
    pub motion: bool,
}

/// Where the time of one GPU render went, seconds.
#[derive(Debug, Clone, Copy, Default)]
pub struct GpuTimings {
    /// f64 per-tile footprint records on the CPU.
    pub tiles_s: f64,
    /// Buffer creation and uploads (drive, tiles, parameters).
    pub upload_s: f64,
    /// Kernel execution (submit to completion).
    pub kernel_s: f64,
    /// Pipelines built during this render (0 when every variant was cached).
    pub compile_s: f64,
    /// Copy to a mappable buffer, map and copy out.
    pub readback_s: f64,
    /// Number of bands.
    pub bands: u32,
    /// Tiles of each class, [zero, Fourier, general].
    pub tiles: [u64; 3],
}

/// A headless wgpu device with the kernel's shader module and a cache of its specialised
/// pipelines; create once, render many.
pub struct GpuContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    module: wgpu::ShaderModule,
    pipeline_layout: wgpu::PipelineLayout,
    pipelines: Mutex<HashMap<Variant, wgpu::ComputePipeline>>,
    layout: wgpu::BindGroupLayout,
    max_binding: u64,
    /// Adapter name and driver, e.g. "llvmpipe (LLVM 15.0.7, 256 bits) (Vulkan, Cpu)".
    pub adapter: String,
    /// Kind of adapter (`Cpu` for lavapipe).
    pub device_type: wgpu::DeviceType,
    /// Seconds spent creating the instance, adapter and device.
    pub init_s: f64,
    /// Seconds spent compiling the shader module (the pipelines are built on first use, see
    /// [`GpuTimings::compile_s`]).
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

/// A private runtime folder for Mesa's Vulkan driver when the environment has no valid
/// `XDG_RUNTIME_DIR` (CI, containers, `sudo`; without one every Vulkan instance prints
/// "XDG_RUNTIME_DIR is invalid or not set" on stderr), or `None` when it has one or the folder
/// cannot be made. The folder, `moire-xdg-UID` under the system temp folder, is created mode
/// 0700 as the XDG spec requires and reused by every run. A binary sets the variable to it at
/// the start of `main`, before any thread exists.
pub fn private_runtime_dir() -> Option<std::path::PathBuf> {
    let valid = std::env::var_os("XDG_RUNTIME_DIR")
        .map(std::path::PathBuf::from)
        .is_some_and(|p| p.is_absolute() && p.is_dir());
    if valid {
        return None;
    }
    #[cfg(unix)]
    let uid = {
        use std::os::unix::fs::MetadataExt;
        std::fs::metadata("/proc/self")
            .map(|m| m.uid().to_string())
            .ok()?
    };
    #[cfg(not(unix))]
    let uid = "user".to_string();
    let dir = std::env::temp_dir().join(format!("moire-xdg-{uid}"));
    std::fs::create_dir_all(&dir).ok()?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).ok()?;
    }
    Some(dir)
}

/// Whether a hardware Vulkan adapter (discrete, integrated or virtual GPU; not a CPU driver
/// such as lavapipe) exists. Enumerates adapters without opening a device.
pub fn hardware_adapter_present() -> bool {
    // On Linux a hardware Vulkan driver needs a DRM render node or NVIDIA's device files:
    // without either, skip the ~0.1 s instance creation and driver scan.
    #[cfg(target_os = "linux")]
    {
        let has = |dir: &str, prefix: &str| {
            std::fs::read_dir(dir).is_ok_and(|d| {
                d.flatten()
                    .any(|e| e.file_name().to_string_lossy().starts_with(prefix))
            })
        };
        if !has("/dev/dri", "renderD") && !has("/dev", "nvidia") {
            return false;
        }
    }
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::VULKAN;
    let instance = wgpu::Instance::new(desc);
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::VULKAN))
        .iter()
        .any(|a| {
            matches!(
                a.get_info().device_type,
                wgpu::DeviceType::DiscreteGpu
                    | wgpu::DeviceType::IntegratedGpu
                    | wgpu::DeviceType::VirtualGpu
            )
        })
}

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
                storage(4, true),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("integrate"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu(format!("shader module: {e}")));
        }
        let compile_s = t1.elapsed().as_secs_f64();
        Ok(GpuContext {
            device,
            queue,
            module,
            pipeline_layout,
            pipelines: Mutex::new(HashMap::new()),
            layout,
            max_binding,
            adapter: adapter_name,
            device_type: info.device_type,
            init_s,
            compile_s,
        })
    }

    /// The pipeline of a variant, built on first use; the seconds spent building it (0 when
    /// cached).
    fn pipeline(&self, v: Variant) -> Result<(wgpu::ComputePipeline, f64), RenderError> {
        let mut cache = self
            .pipelines
            .lock()
            .map_err(|_| RenderError::Gpu("pipeline cache poisoned".into()))?;
        if let Some(p) = cache.get(&v) {
            return Ok((p.clone(), 0.0));
        }
        let t = Instant::now();
        let b = |x: bool| if x { 1.0 } else { 0.0 };
        let constants = [
            ("FOURIER_ONLY", b(v.fourier_only)),
            ("UNIFORM", b(v.uniform)),
            ("HAS_PSF", b(v.psf)),
            ("HAS_BOX", b(v.boxed)),
            ("N_NODES", v.nodes as f64),
            ("MOTION", b(v.motion)),
        ];
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipeline = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some("integrate"),
                layout: Some(&self.pipeline_layout),
                module: &self.module,
                entry_point: Some("main"),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &constants,
                    zero_initialize_workgroup_memory: false,
                },
                cache: None,
            });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu(format!("pipeline creation ({v:?}): {e}")));
        }
        cache.insert(v, pipeline.clone());
        Ok((pipeline, t.elapsed().as_secs_f64()))
    }

    /// Variants built so far.
    pub fn cached_variants(&self) -> Vec<Variant> {
        self.pipelines
            .lock()
            .map(|c| c.keys().copied().collect())
            .unwrap_or_default()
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
        let drive_words: Vec<f32> = match setup.screen.drive() {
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
        let list_buf = self.buffer(
            "tile list",
            band_tiles * 4,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        );
        let params_buf = self.buffer(
            "params",
            std::mem::size_of::<Params>() as u64,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        let out_buf = self.buffer(
            "electrons",
            out_bytes,
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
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
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: list_buf.as_entire_binding(),
                },
            ],
        });
        tm.upload_s += t_up.elapsed().as_secs_f64();

        let uniform = setup.screen.drive().is_none();
        let nodes = setup.nodes.len().clamp(1, 16) as u32;
        let motion = setup.motion.is_some();
        let mut out = vec![0.0f32; w as usize * h as usize];
        let mut row0 = 0u32;
        while row0 < h {
            let rows = band_rows.min(h - row0);
            tm.bands += 1;
            let t = Instant::now();
            let band = prepare_band(setup, row0, rows)?;
            // Tile lists: the Fourier tiles, then the general ones.
            let mut list: Vec<u32> = Vec::with_capacity(band.class.len());
            list.extend(
                (0..band.class.len() as u32)
                    .filter(|&k| band.class[k as usize] == TileClass::Fourier),
            );
            let n_fourier = list.len() as u32;
            list.extend(
                (0..band.class.len() as u32)
                    .filter(|&k| band.class[k as usize] == TileClass::General),
            );
            let n_general = list.len() as u32 - n_fourier;
            let n_zero = band.class.len() as u32 - n_fourier - n_general;
            tm.tiles[0] += n_zero as u64;
            tm.tiles[1] += n_fourier as u64;
            tm.tiles[2] += n_general as u64;
            tm.tiles_s += t.elapsed().as_secs_f64();

            let mut passes = Vec::new();
            if n_fourier > 0 {
                let v = Variant {
                    fourier_only: true,
                    uniform,
                    psf: true,
                    boxed: false,
                    nodes,
                    motion,
                };
                let (p, c) = self.pipeline(v)?;
                tm.compile_s += c;
                passes.push((p, n_fourier));
            }
            if n_general > 0 {
                let v = Variant {
                    fourier_only: false,
                    uniform,
                    psf: band.general_psf,
                    boxed: band.general_box,
                    nodes,
                    motion,
                };
                let (p, c) = self.pipeline(v)?;
                tm.compile_s += c;
                passes.push((p, n_general));
            }

            let t = Instant::now();
            self.queue
                .write_buffer(&tiles_buf, 0, bytemuck::cast_slice(&band.records));
            if !list.is_empty() {
                self.queue
                    .write_buffer(&list_buf, 0, bytemuck::cast_slice(&list));
            }
            let mut pv = params(setup, row0, rows, tiles_x);
            pv.list = [n_fourier, n_general, LIST_STRIDE, 0];
            self.queue
                .write_buffer(&params_buf, 0, bytemuck::bytes_of(&pv));
            tm.upload_s += t.elapsed().as_secs_f64();

            let t = Instant::now();
            let n_bytes = rows as u64 * w as u64 * 4;
            let mut enc = self
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("integrate"),
                });
            if n_zero > 0 {
                // Tiles off the screen are exactly zero: clear instead of dispatching them.
                enc.clear_buffer(&out_buf, 0, Some(n_bytes));
            }
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("integrate"),
                    timestamp_writes: None,
                });
                pass.set_bind_group(0, &bind, &[]);
                // One workgroup per tile of the class's list.
                for (pipeline, n) in &passes {
                    pass.set_pipeline(pipeline);
                    pass.dispatch_workgroups((*n).min(LIST_STRIDE), n.div_ceil(LIST_STRIDE), 1);
                }
            }
            let idx = self.queue.submit([enc.finish()]);
            self.wait(idx)?;
            tm.kernel_s += t.elapsed().as_secs_f64();

            let t = Instant::now();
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

/// The kernel's uniform block, field for field the WGSL `Params` struct of
/// `shaders/integrate.wgsl` (every field a 16-byte vec4 or array of them, so the std140 layout
/// is the C layout; `params_struct_matches_the_shader` checks names and offsets with naga).
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    /// Window width, first row of this band (window-relative), rows in this band, tiles across.
    pub win: [u32; 4],
    /// Screen width, screen height (cells), uniform-drive flag, Gauss–Legendre nodes per axis.
    pub screen: [i32; 4],
    /// CFA colour of 2×2 block position (c, r) at index r · 2 + c.
    pub cfa: [u32; 4],
    /// CFA cell side (px), window x0, window y0 (full image), exposure time nodes (0: still).
    pub cfa2: [u32; 4],
    /// Uniform drive r, g, b; electrons per unit.
    pub uni: [f32; 4],
    /// Half aperture (px), aperture side² (px²), aperture side (px), unused.
    pub aper: [f32; 4],
    /// Subpixel rectangle per primary: x0, y0, x1, y1 (cells).
    pub rects: [[f32; 4]; 3],
    /// Subpixel rectangle areas (cells²).
    pub rect_area: [f32; 4],
    /// Crosstalk row per filter colour k: its response to primaries 0..2.
    pub xtalk: [[f32; 4]; 3],
    /// Gauss–Legendre nodes on [−½, ½]: (t, w, 0, 0).
    pub nodes: [[f32; 4]; 16],
    /// Per primary p and axis a, the harmonic amplitudes `2 sin(πkw)/(πk)`, k = 1..K_MAX, at
    /// flat index (p · 2 + a) · K_MAX + k − 1.
    pub harm: [[f32; 4]; 36],
    /// Per primary: `e^{−2πi c}` of the subpixel centre along x (cos, sin) and y (cos, sin).
    pub rot: [[f32; 4]; 3],
    /// Tile list: Fourier tiles, general tiles, workgroups per dispatch row, unused.
    pub list: [u32; 4],
    /// Camera motion: per exposure time node, the pixel offset `(Δu, Δv)` and weight, 0
    /// ([`crate::motion::ImageMotion::tile_offsets`]).
    pub motion: [[f32; 4]; MAX_TIME],
}

/// Exposure time nodes the kernel holds (`MAX_TIME` in the shader).
const MAX_TIME: usize = moire_model::motion::MAX_TIME_NODES as usize;

/// The uniform block of one band.
fn params(setup: &Setup, row0: u32, rows: u32, tiles_x: u32) -> Params {
    let [x0, y0, w, _] = setup.window_px;
    let s = &setup.screen;
    let f = |x: f64| x as f32;
    let nodes = &setup.nodes;
    let mut p = Params {
        win: [w, row0, rows, tiles_x],
        screen: [
            s.resolution_px[0] as i32,
            s.resolution_px[1] as i32,
            i32::from(s.drive().is_none()),
            nodes.len().min(16) as i32,
        ],
        cfa: [0, 1, 2, 3].map(|k: u32| setup.cfa.color_at(k & 1, k >> 1) as u32),
        cfa2: [
            setup.cfa_cell,
            x0,
            y0,
            setup.motion.as_ref().map_or(0, |m| m.nodes.len() as u32),
        ],
        uni: [
            s.uniform[0],
            s.uniform[1],
            s.uniform[2],
            f(setup.electrons_per_unit),
        ],
        aper: [
            f(setup.aperture_px / 2.0),
            f(setup.aperture_px * setup.aperture_px),
            f(setup.aperture_px),
            0.0,
        ],
        rects: s.rects.map(|r| [f(r.x0), f(r.y0), f(r.x1), f(r.y1)]),
        rect_area: [
            f(s.rects[0].area()),
            f(s.rects[1].area()),
            f(s.rects[2].area()),
            0.0,
        ],
        xtalk: setup
            .crosstalk
            .map(|row| [f(row[0]), f(row[1]), f(row[2]), 0.0]),
        nodes: [[0.0; 4]; 16],
        harm: [[0.0; 4]; 36],
        rot: [[0.0; 4]; 3],
        list: [0, 0, LIST_STRIDE, 0],
        motion: [[0.0; 4]; MAX_TIME],
    };
    if let Some(m) = &setup.motion {
        for (dst, o) in p.motion.iter_mut().zip(m.tile_offsets()) {
            *dst = [f(o[0]), f(o[1]), f(o[2]), 0.0];
        }
    }
    for (k, n) in p.nodes.iter_mut().enumerate() {
        let (t, wt) = nodes.get(k).copied().unwrap_or((0.0, 0.0));
        *n = [f(t), f(wt), 0.0, 0.0];
    }
    let h = Harmonics::new(&s.rects);
    let flat: &mut [f32] = bytemuck::cast_slice_mut(&mut p.harm);
    for pr in 0..3 {
        for ax in 0..2 {
            let base = (pr * 2 + ax) * FOURIER_K_MAX;
            for k in 1..=FOURIER_K_MAX {
                flat[base + k - 1] = f(h.amp[pr][ax][k]);
            }
        }
    }
    p.rot = h
        .rot
        .map(|r| [f(r[0][0]), f(r[0][1]), f(r[1][0]), f(r[1][1])]);
    p
}

/// Node spacing of a tile `n` pixels wide: nodes at 0, m, 2m (pixel offsets in the tile).
pub(crate) fn node_spacing(n: u32) -> f64 {
    ((n as f64 - 1.0) / 2.0).max(0.5)
}

/// The biquadratic Lagrange weights of the three nodes at `t ∈ [−1, 1]`.
pub(crate) fn lagrange(t: f64) -> [f64; 3] {
    [0.5 * t * (t - 1.0), 1.0 - t * t, 0.5 * t * (t + 1.0)]
}

/// The exact f64 footprint ([`footprint_values`]) at the 3 × 3 nodes of the tile whose first
/// pixel is window pixel `(px, py)` and whose size is `nw × nh` (nodes at pixel offsets 0, m, 2m
/// with m = [`node_spacing`]; node `3b + a` is the a-th along x and b-th along y), taken at the
/// node's mid-exposure point ([`Setup::mid_exposure_px`]), except the relative illumination,
/// which is the node's own ([`Setup::relative_illumination_px`]).
///
/// # Errors
/// [`RenderError::NotInView`] when a node misses the screen plane.
pub(crate) fn tile_nodes(
    setup: &Setup,
    px: u32,
    py: u32,
    nw: u32,
    nh: u32,
) -> Result<[[f64; 10]; 9], RenderError> {
    let [x0, y0, _, _] = setup.window_px;
    let (mx, my) = (node_spacing(nw), node_spacing(nh));
    let mut nodes = [[0.0f64; 10]; 9];
    for b in 0..3 {
        for a in 0..3 {
            let (x, y) = (
                (x0 + px) as f64 + a as f64 * mx,
                (y0 + py) as f64 + b as f64 * my,
            );
            // With camera motion, the row's mid-exposure point (the skew).
            let [mx_px, my_px] = setup.mid_exposure_px(x, y);
            nodes[b * 3 + a] =
                footprint_values(setup, mx_px, my_px).ok_or(RenderError::NotInView {
                    x: (x.round() as u32).min(x0 + px + nw - 1),
                    y: (y.round() as u32).min(y0 + py + nh - 1),
                })?;
            if setup.motion.is_some() {
                // The relative illumination stays with the sensor position.
                nodes[b * 3 + a][9] = setup.relative_illumination_px(x, y);
            }
        }
    }
    Ok(nodes)
}

/// One band's tile records and tile classes.
#[derive(Debug, Clone)]
pub struct Band {
    /// [`TILE_STRIDE`] f32 per tile, tile-row-major.
    pub records: Vec<f32>,
    /// Class of each tile.
    pub class: Vec<TileClass>,
    /// Some general tile has σ > 0 at a node (the general kernel needs the PSF paths).
    pub general_psf: bool,
    /// Some general tile has σ ≈ 0 at a node (the general kernel needs the exact box integral).
    pub general_box: bool,
}

/// Safety margins of the tile classification: cells added to every reach, and the relative
/// growth of the Jacobian, σ and reach bounds over the tile's nodes.
pub(crate) const CLASS_MARGIN_CELLS: f64 = 0.05;
const CLASS_GROWTH: f64 = 1.02;
/// Below this σ (px) at a node the tile counts as possibly PSF-free (exact box path).
const SIGMA_ZERO_PX: f64 = 1e-6;

/// The conservative per-tile decision of which paths the kernel's pixels can take.
pub(crate) struct Classifier<'a> {
    res: [i64; 2],
    /// Per primary: [lo, hi] of the subpixel rectangle along x and y (cells).
    rects: [[[f64; 2]; 2]; 3],
    /// Largest aperture node offset, px (`a · |t₀|`).
    tm: f64,
    /// Half the aperture, px.
    half: f64,
    drive: Option<&'a [[f32; 3]]>,
    /// Smallest blur (cells) the Fourier path takes with at most `FOURIER_K_MAX` harmonics.
    s_min: f64,
    /// Largest offset of the exposure's time nodes from a pixel's mid-exposure point, px.
    motion_px: f64,
}

impl<'a> Classifier<'a> {
    pub(crate) fn new(setup: &'a Setup) -> Classifier<'a> {
        let r = &setup.screen.rects;
        Classifier {
            res: setup.screen.resolution_px.map(i64::from),
            rects: [0, 1, 2].map(|p| [[r[p].x0, r[p].x1], [r[p].y0, r[p].y1]]),
            tm: setup.aperture_px * setup.nodes.first().map_or(0.0, |n| n.0.abs()),
            half: setup.aperture_px / 2.0,
            drive: setup.screen.drive(),
            s_min: (crate::aperture::FOURIER_CUT / (2.0 * std::f64::consts::PI.powi(2))).sqrt()
                / FOURIER_K_MAX as f64,
            motion_px: setup.motion_reach_px(),
        }
    }

    /// Whether primary `p` has one drive value over the cells `[i0, i1] × [j0, j1]` (on screen).
    fn flat(&self, p: usize, [i0, i1]: [i64; 2], [j0, j1]: [i64; 2]) -> bool {
        let Some(d) = self.drive else { return true };
        let w = self.res[0] as usize;
        let (i0, i1, j0, j1) = (i0 as usize, i1 as usize, j0 as usize, j1 as usize);
        let v = d[j0 * w + i0][p];
        (j0..=j1).all(|j| d[j * w + i0..=j * w + i1].iter().all(|c| c[p] == v))
    }

    /// Class of a tile from its nine f64 footprint nodes ([`footprint_values`]), and whether
    /// its nodes have σ > 0 / σ ≈ 0.
    pub(crate) fn classify(&self, nodes: &[[f64; 10]; 9]) -> (TileClass, bool, bool) {
        let mut q = [[f64::MAX, f64::MIN]; 2];
        let mut jsum = [0.0f64; 2];
        let mut jn = [[f64::MAX, 0.0f64]; 2];
        let mut sig = [[f64::MAX, f64::MIN]; 3];
        for n in nodes {
            for ax in 0..2 {
                q[ax] = [q[ax][0].min(n[ax]), q[ax][1].max(n[ax])];
                let (a, b) = (n[2 + 2 * ax], n[3 + 2 * ax]);
                jsum[ax] = jsum[ax].max(a.abs() + b.abs());
                let l = a.hypot(b);
                jn[ax] = [jn[ax][0].min(l), jn[ax][1].max(l)];
            }
            for p in 0..3 {
                sig[p] = [sig[p][0].min(n[6 + p]), sig[p][1].max(n[6 + p])];
            }
        }
        let any_psf = sig.iter().any(|s| s[1] > SIGMA_ZERO_PX);
        let any_box = sig.iter().any(|s| s[0] <= SIGMA_ZERO_PX);
        // Cells along `ax` that primary `p` can reach with a half-width of `r` cells.
        let range = |p: usize, ax: usize, r: f64| -> [i64; 2] {
            let [lo, hi] = self.rects[p][ax];
            let r = CLASS_GROWTH * r + CLASS_MARGIN_CELLS;
            [
                (q[ax][0] - r - hi).floor() as i64,
                (q[ax][1] + r - lo).floor() as i64 + 1,
            ]
        };
        let off = |c: [i64; 2], ax: usize| c[1] < 0 || c[0] >= self.res[ax];
        let on = |c: [i64; 2], ax: usize| c[0] >= 0 && c[1] < self.res[ax];
        if any_box && !any_psf {
            // Exact box path only: zero when every primary's aperture misses the screen.
            let half = self.half + self.motion_px;
            let zero = (0..3).all(|p| (0..2).any(|ax| off(range(p, ax, half * jsum[ax]), ax)));
            let class = if zero {
                TileClass::Zero
            } else {
                TileClass::General
            };
            return (class, false, true);
        }
        if any_box {
            return (TileClass::General, any_psf, true);
        }
        let (mut zero, mut fourier) = (true, true);
        for (p, sp) in sig.iter().enumerate() {
            let mut c = [[0i64; 2]; 2];
            let (mut p_off, mut p_four) = (false, true);
            for ax in 0..2 {
                let reach = FAST_REACH_SIGMAS * sp[1] * jn[ax][1];
                c[ax] = range(p, ax, (self.tm + self.motion_px) * jsum[ax] + reach);
                p_off |= off(c[ax], ax);
                p_four &= on(c[ax], ax) && sp[0] * jn[ax][0] >= CLASS_GROWTH * self.s_min;
            }
            zero &= p_off;
            fourier &= p_four && self.flat(p, c[0], c[1]);
        }
        let class = if zero {
            TileClass::Zero
        } else if fourier {
            TileClass::Fourier
        } else {
            TileClass::General
        };
        (class, true, false)
    }
}

/// Tile records and classes for rows `row0 .. row0 + rows` of the window (`row0` a multiple of
/// [`TILE`]).
///
/// # Errors
/// [`RenderError::NotInView`] when a node misses the screen plane.
pub fn prepare_band(setup: &Setup, row0: u32, rows: u32) -> Result<Band, RenderError> {
    use rayon::prelude::*;
    let [_, _, w, _] = setup.window_px;
    let tiles_x = w.div_ceil(TILE);
    let tiles_y = rows.div_ceil(TILE);
    let n_tiles = (tiles_x * tiles_y) as usize;
    let classifier = Classifier::new(setup);
    let mut records = vec![0.0f32; n_tiles * TILE_STRIDE];
    let mut class = vec![(TileClass::General, false, false); n_tiles];
    records
        .par_chunks_mut(TILE_STRIDE)
        .zip(class.par_iter_mut())
        .enumerate()
        .try_for_each(|(k, (rec, cl))| {
            let (tx, ty) = (k as u32 % tiles_x, k as u32 / tiles_x);
            let (px, py) = (tx * TILE, row0 + ty * TILE);
            let (nw, nh) = (TILE.min(w - px), TILE.min(rows - ty * TILE));
            let (mx, my) = (node_spacing(nw), node_spacing(nh));
            let nodes = tile_nodes(setup, px, py, nw, nh)?;
            *cl = classifier.classify(&nodes);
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
    let general = class.iter().filter(|c| c.0 == TileClass::General);
    let (general_psf, general_box) = general.fold((false, false), |a, c| (a.0 | c.1, a.1 | c.2));
    Ok(Band {
        records,
        class: class.into_iter().map(|c| c.0).collect(),
        general_psf,
        general_box,
    })
}

/// Tile records for rows `row0 .. row0 + rows` of the window (`row0` a multiple of [`TILE`]),
/// [`TILE_STRIDE`] f32 each, tile-row-major.
///
/// # Errors
/// [`RenderError::NotInView`] when a node misses the screen plane.
pub fn prepare_tiles(setup: &Setup, row0: u32, rows: u32) -> Result<Vec<f32>, RenderError> {
    prepare_band(setup, row0, rows).map(|b| b.records)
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
            let (gx, gy) = ((x0 + x) as f64, (y0 + y) as f64);
            let [mx_px, my_px] = setup.mid_exposure_px(gx, gy);
            let mut exact =
                footprint_values(setup, mx_px, my_px).ok_or(RenderError::NotInView {
                    x: x0 + x,
                    y: y0 + y,
                })?;
            if setup.motion.is_some() {
                exact[9] = setup.relative_illumination_px(gx, gy);
            }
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

    /// `Params` has the WGSL struct's members, in order, at the same byte offsets, and its size.
    #[test]
    fn params_struct_matches_the_shader() {
        let module = naga::front::wgsl::parse_str(SHADER).expect("integrate.wgsl parses");
        let (members, span) = module
            .types
            .iter()
            .find_map(|(_, t)| match (&t.name, &t.inner) {
                (Some(n), naga::TypeInner::Struct { members, span }) if n == "Params" => {
                    Some((members.clone(), *span))
                }
                _ => None,
            })
            .expect("struct Params");
        let host = [
            ("win", std::mem::offset_of!(Params, win)),
            ("screen", std::mem::offset_of!(Params, screen)),
            ("cfa", std::mem::offset_of!(Params, cfa)),
            ("cfa2", std::mem::offset_of!(Params, cfa2)),
            ("uni", std::mem::offset_of!(Params, uni)),
            ("aper", std::mem::offset_of!(Params, aper)),
            ("rects", std::mem::offset_of!(Params, rects)),
            ("rect_area", std::mem::offset_of!(Params, rect_area)),
            ("xtalk", std::mem::offset_of!(Params, xtalk)),
            ("nodes", std::mem::offset_of!(Params, nodes)),
            ("harm", std::mem::offset_of!(Params, harm)),
            ("rot", std::mem::offset_of!(Params, rot)),
            ("list", std::mem::offset_of!(Params, list)),
            ("motion", std::mem::offset_of!(Params, motion)),
        ];
        assert_eq!(members.len(), host.len());
        for (m, (name, offset)) in members.iter().zip(host) {
            assert_eq!(m.name.as_deref(), Some(name));
            assert_eq!(m.offset as usize, offset, "{name}");
        }
        assert_eq!(span as usize, std::mem::size_of::<Params>());
    }

    /// The constants the kernel shares with the host are the host's: every `const` of the WGSL
    /// that mirrors one here has the same value (the shader cannot import Rust constants).
    #[test]
    fn shader_constants_match_the_host() {
        let wgsl = |name: &str| -> f64 {
            let line = SHADER
                .lines()
                .find(|l| l.starts_with(&format!("const {name}:")))
                .unwrap_or_else(|| panic!("const {name} in integrate.wgsl"));
            let value = line.split('=').nth(1).expect("a value").trim();
            let value = value.trim_end_matches(';').trim_end_matches('u');
            value
                .parse()
                .unwrap_or_else(|e| panic!("{name} = {value}: {e}"))
        };
        let pairs: [(&str, f64); 7] = [
            ("MAX_TIME", MAX_TIME as f64),
            ("TILE", TILE as f64),
            ("TILE_STRIDE", TILE_STRIDE as f64),
            ("LIST_STRIDE", LIST_STRIDE as f64),
            ("K_MAX", FOURIER_K_MAX as f64),
            ("FOURIER_CUT", crate::aperture::FOURIER_CUT),
            ("REACH", crate::aperture::FAST_REACH_SIGMAS),
        ];
        for (name, host) in pairs {
            assert_eq!(wgsl(name), host, "{name}: WGSL vs host");
        }
        // 2π² and 2π as the shader spells them, to f32 precision.
        assert!((wgsl("TWO_PI_SQ") - 2.0 * std::f64::consts::PI.powi(2)).abs() < 1e-5);
        assert!((wgsl("TAU") - std::f64::consts::TAU).abs() < 1e-6);
    }

    use crate::testutil::default_setup as setup;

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
