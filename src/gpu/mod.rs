//! The wgpu engine: a [`Gpu`] context that creates its own device or borrows a host's, a
//! pipeline cache keyed by kernel name, upload and readback helpers, and the kernels
//! (`shaders/<op>.wgsl`, each with a wrapper here and a CPU reference it is tested against in
//! `kernels-tests/`).
//!
//! Embedding: a host that already owns a `wgpu::Device` (Bevy, egui, any renderer) creates it
//! with at least [`Gpu::required_features`] and [`Gpu::required_limits`] and hands it to
//! [`Gpu::from_device`]; the engine never installs a global error handler on it and records into
//! the host's command encoders. Pipeline creation runs inside an error scope whose error names
//! the kernel.

pub mod backend;
pub mod basis;
pub mod denoiser;
pub mod pool;
pub mod sampler;
pub mod skin;
pub mod spmm;

use std::collections::HashMap;
use std::sync::Mutex;

pub use pool::{BufferPool, PoolStats, Pooled};

/// Errors of the GPU layer.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no GPU adapter found (backends from WGPU_BACKEND or all): {0}")]
    NoAdapter(String),
    #[error("could not create a device on {adapter}: {reason}")]
    Device { adapter: String, reason: String },
    #[error("kernel `{kernel}`: {reason}")]
    Kernel {
        kernel: &'static str,
        reason: String,
    },
    #[error("{op}: shape mismatch: {detail}")]
    Shape { op: &'static str, detail: String },
    #[error("reading back `{0}` failed: {1}")]
    Readback(String, String),
}

/// A device and queue with the engine's pipeline cache.
pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    /// Name and backend of the adapter (e.g. "llvmpipe (LLVM 15.0.6, 256 bits)" on Vulkan).
    pub adapter: String,
    /// A software rasterizer on the CPU (lavapipe, WARP): correct, but slower than the CPU
    /// reference for the denoiser, which then stays on the CPU unless asked (`--gpu`).
    pub software: bool,
    /// The device has `Features::SUBGROUP` (requested by [`Gpu::new`] when the adapter offers
    /// it): the kernels' subgroup variants are used.
    pub subgroups: bool,
    /// The wrappers' temporaries (uploads, outputs, readback staging), reused across calls.
    pub pool: BufferPool,
    pipelines: Mutex<HashMap<(&'static str, &'static str, u64), wgpu::ComputePipeline>>,
}

impl Gpu {
    /// Features the engine needs from a host's device (none beyond WebGPU's core).
    pub fn required_features() -> wgpu::Features {
        wgpu::Features::empty()
    }

    /// Features the engine uses when a device has them: `SUBGROUP`, for the kernels' subgroup
    /// variants (`csr_spmm_subgroup`, `layernorm_subgroup`, `attention_subgroup`, the linears'
    /// `gemv_subgroup`). A host asks for `required_features() | (adapter.features() &
    /// optional_features())`; without them every kernel has its plain f32 path.
    pub fn optional_features() -> wgpu::Features {
        wgpu::Features::SUBGROUP
    }

    /// Limits the engine needs from a host's device: the WebGPU defaults.
    pub fn required_limits() -> wgpu::Limits {
        wgpu::Limits::default()
    }

    /// Creates an instance (backends from `WGPU_BACKEND`), an adapter and a device. The
    /// adapter: the first whose name contains `WGPU_ADAPTER_NAME` (case-insensitive; an error
    /// listing the adapters present when none does), else the one `WGPU_POWER_PREF` (`high`,
    /// the default, or `low`) prefers. With `SPECTRALFLOW_NO_GPU` set there is none (how the
    /// tests and CI try a machine without any adapter).
    pub fn new() -> Result<Gpu, GpuError> {
        if std::env::var_os("SPECTRALFLOW_NO_GPU").is_some() {
            return Err(GpuError::NoAdapter(
                "SPECTRALFLOW_NO_GPU is set: adapters hidden".into(),
            ));
        }
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = match std::env::var("WGPU_ADAPTER_NAME") {
            Ok(want) => {
                let adapters =
                    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
                let key = want.to_lowercase();
                match adapters
                    .iter()
                    .position(|a| a.get_info().name.to_lowercase().contains(&key))
                {
                    Some(i) => adapters.into_iter().nth(i).expect("the adapter just found"),
                    None => {
                        let present: Vec<String> =
                            adapters.iter().map(|a| a.get_info().name).collect();
                        return Err(GpuError::NoAdapter(format!("WGPU_ADAPTER_NAME={want:?} matches none of the adapters present: {present:?}")));
                    }
                }
            }
            Err(_) => pollster::block_on(
                instance.request_adapter(&wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::from_env()
                        .unwrap_or(wgpu::PowerPreference::HighPerformance),
                    force_fallback_adapter: false,
                    compatible_surface: None,
                    ..Default::default()
                }),
            )
            .map_err(|e| GpuError::NoAdapter(e.to_string()))?,
        };
        Self::with_adapter(&adapter)
    }

    /// Creates the engine's device on a chosen adapter (with the adapter's storage limits and,
    /// where it has them, [`Gpu::optional_features`]).
    pub fn with_adapter(adapter: &wgpu::Adapter) -> Result<Gpu, GpuError> {
        let info = adapter.get_info();
        let name = format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type);
        // Ask for the adapter's own storage limits (lavapipe: 128 MiB bindings) so large
        // tensors use what the device really has; the ops split work beyond them.
        let have = adapter.limits();
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: have.max_storage_buffer_binding_size,
            max_buffer_size: have.max_buffer_size,
            // The skinning kernel binds 7 storage buffers; WebGPU's default is 8.
            max_storage_buffers_per_shader_stage: have.max_storage_buffers_per_shader_stage,
            ..Self::required_limits()
        };
        // Optional: subgroup operations, for the kernels' subgroup variants.
        let optional = adapter.features() & Self::optional_features();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("spectralflow"),
            required_features: Self::required_features() | optional,
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device {
            adapter: name.clone(),
            reason: e.to_string(),
        })?;
        let subgroups = device.features().contains(wgpu::Features::SUBGROUP);
        Ok(Gpu {
            device,
            queue,
            adapter: name,
            software: info.device_type == wgpu::DeviceType::Cpu,
            subgroups,
            pool: BufferPool::default(),
            pipelines: Mutex::new(HashMap::new()),
        })
    }

    /// Borrows a host's device and queue (created with at least [`Gpu::required_features`]
    /// and [`Gpu::required_limits`]; with whatever of [`Gpu::optional_features`] it has, the
    /// subgroup variants are used). The adapter's name and type are read from the device.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue) -> Gpu {
        let subgroups = device.features().contains(wgpu::Features::SUBGROUP);
        let info = device.adapter_info();
        let adapter = format!(
            "{} ({:?}, {:?}; host device)",
            info.name, info.backend, info.device_type
        );
        let software = info.device_type == wgpu::DeviceType::Cpu;
        Gpu {
            device,
            queue,
            adapter,
            software,
            subgroups,
            pool: BufferPool::default(),
            pipelines: Mutex::new(HashMap::new()),
        }
    }

    /// The cached compute pipeline of kernel `name` (entry point `main`), created on first use
    /// inside a validation error scope.
    pub fn pipeline(
        &self,
        name: &'static str,
        source: &str,
    ) -> Result<wgpu::ComputePipeline, GpuError> {
        self.pipeline_entry(name, source, "main")
    }

    /// As [`Gpu::pipeline`], for entry point `entry` of the kernel's module. The cache is keyed
    /// by the source too: another WGSL text under the same name (a specialized variant) gets
    /// its own pipeline.
    pub fn pipeline_entry(
        &self,
        name: &'static str,
        source: &str,
        entry: &'static str,
    ) -> Result<wgpu::ComputePipeline, GpuError> {
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        source.hash(&mut h);
        let key = (name, entry, h.finish());
        if let Some(p) = self.pipelines.lock().expect("pipeline cache").get(&key) {
            return Ok(p.clone());
        }
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = self
            .device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            });
        let pipeline = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: None,
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Kernel {
                kernel: name,
                reason: e.to_string(),
            });
        }
        self.pipelines
            .lock()
            .expect("pipeline cache")
            .insert(key, pipeline.clone());
        Ok(pipeline)
    }

    /// A storage buffer holding `data`.
    pub fn upload<T: bytemuck::Pod>(&self, label: &str, data: &[T]) -> wgpu::Buffer {
        use wgpu::util::DeviceExt;
        let bytes: &[u8] = bytemuck::cast_slice(data);
        // Zero-length bindings are invalid: keep at least one element's worth.
        let padded;
        let contents = if bytes.is_empty() {
            padded = vec![0u8; 4];
            &padded[..]
        } else {
            bytes
        };
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
            })
    }

    /// A uniform buffer holding one parameter struct.
    pub fn upload_uniform<T: bytemuck::Pod>(&self, label: &str, value: &T) -> wgpu::Buffer {
        use wgpu::util::DeviceExt;
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::bytes_of(value),
                usage: wgpu::BufferUsages::UNIFORM,
            })
    }

    /// A zeroed storage buffer of `len` f32.
    pub fn zeros_f32(&self, label: &str, len: usize) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (len.max(1) * 4) as u64,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// A pooled storage buffer holding `data` (written through the queue: drop it only after
    /// the commands that read it are submitted, see [`pool`]).
    pub fn upload_pooled<T: bytemuck::Pod>(&self, label: &str, data: &[T]) -> Pooled<'_> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let buf = self.pool.take(
            &self.device,
            label,
            bytes.len() as u64,
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
        );
        if !bytes.is_empty() {
            self.queue.write_buffer(&buf, 0, bytes);
        }
        buf
    }

    /// A pooled storage buffer of `len` f32 that only kernels write (contents undefined until
    /// they do; it can go back to the pool once its commands are recorded, see [`pool`]).
    pub fn scratch(&self, label: &str, len: usize) -> Pooled<'_> {
        self.pool.take(
            &self.device,
            label,
            (len.max(1) * 4) as u64,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        )
    }

    /// Copies `len` f32 out of `buffer` and waits for them (through a pooled staging buffer).
    pub fn read_f32(
        &self,
        label: &str,
        buffer: &wgpu::Buffer,
        len: usize,
    ) -> Result<Vec<f32>, GpuError> {
        let size = (len.max(1) * 4) as u64;
        let staging = self.pool.take(
            &self.device,
            "readback",
            size,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
        enc.copy_buffer_to_buffer(buffer, 0, &staging, 0, size);
        self.queue.submit([enc.finish()]);
        let out = self.map_read(label, &staging, |data| {
            bytemuck::cast_slice(&data[..len * 4]).to_vec()
        });
        if out.is_err() {
            staging.discard();
        }
        out
    }

    /// Maps a `MAP_READ` buffer whose copies have been submitted, waits for them, hands its
    /// bytes to `read` and unmaps it again (so it can be reused).
    pub fn map_read<T>(
        &self,
        label: &str,
        staging: &wgpu::Buffer,
        read: impl FnOnce(&[u8]) -> T,
    ) -> Result<T, GpuError> {
        let slice = staging.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Readback(label.into(), e.to_string()))?;
        rx.recv()
            .map_err(|e| GpuError::Readback(label.into(), e.to_string()))?
            .map_err(|e| GpuError::Readback(label.into(), e.to_string()))?;
        let data = slice
            .get_mapped_range()
            .map_err(|e| GpuError::Readback(label.into(), format!("{e:?}")))?;
        let out = read(&data);
        drop(data);
        staging.unmap();
        Ok(out)
    }
}

/// `src` with `f32_text` replaced by the lines between its comments `// TAG-BEGIN` and
/// `// TAG-END`, uncommented (a kernel's variant kept in its own file: the f16-storage loaders
/// of `linear.wgsl`, `basis_decode.wgsl`, `basis_project.wgsl`). With an empty `f32_text` the
/// block is appended instead.
pub(crate) fn variant_source(kernel: &str, src: &str, f32_text: &str, tag: &str) -> String {
    let (begin, end) = (format!("// {tag}-BEGIN"), format!("// {tag}-END"));
    assert!(
        src.contains(&begin) && src.contains(&end),
        "{kernel}: no {tag} block"
    );
    let block = src
        .lines()
        .skip_while(|l| l.trim() != begin)
        .skip(1)
        .take_while(|l| l.trim() != end)
        .map(|l| l.strip_prefix("// ").unwrap_or(l.trim_start_matches("//")))
        .collect::<Vec<_>>()
        .join("\n");
    if f32_text.is_empty() {
        return format!("{src}\n{block}\n");
    }
    assert!(
        src.contains(f32_text),
        "{kernel}: the text the {tag} variant replaces is not where it expects it"
    );
    src.replace(f32_text, &block)
}

/// A 2-D workgroup grid for `groups` workgroups within the 65,535-per-dimension limit:
/// `(groups_x, groups_y)` with `groups_x · groups_y ≥ groups`.
pub fn grid(groups: u32) -> (u32, u32) {
    const MAX: u32 = 65_535;
    if groups <= MAX {
        (groups.max(1), 1)
    } else {
        (MAX, groups.div_ceil(MAX))
    }
}

/// A binding of `len_floats` 4-byte elements of `buf` starting at element `offset_floats` (the
/// offset must be a multiple of 64 elements: 256 bytes, WebGPU's storage offset alignment).
pub(crate) fn range_binding(
    buf: &wgpu::Buffer,
    offset_floats: usize,
    len_floats: usize,
) -> wgpu::BindingResource<'_> {
    wgpu::BindingResource::Buffer(wgpu::BufferBinding {
        buffer: buf,
        offset: (offset_floats * 4) as u64,
        size: std::num::NonZeroU64::new((len_floats.max(1) * 4) as u64),
    })
}

/// Records one compute pass with a single dispatch of `pipeline` over a `(x, y)` workgroup grid.
pub(crate) fn dispatch(
    enc: &mut wgpu::CommandEncoder,
    label: &str,
    pipeline: &wgpu::ComputePipeline,
    bind: &wgpu::BindGroup,
    groups: (u32, u32),
) {
    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
        label: Some(label),
        timestamp_writes: None,
    });
    pass.set_pipeline(pipeline);
    pass.set_bind_group(0, bind, &[]);
    pass.dispatch_workgroups(groups.0, groups.1, 1);
}
