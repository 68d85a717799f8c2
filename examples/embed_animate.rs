//! Embedding the whole product: a host engine that owns its `wgpu::Device` animates a mesh
//! with the shipped model on that device and skins the frames into a GPU buffer it owns, as
//! it would skin into the vertex buffer it draws from.
//!
//! `cargo run --release --example embed_animate [MESH] [ACTION]` (default: the demo mesh,
//! walk). The host must build against the wgpu version spectralflow pins (docs/embedding.md).
//! `tests/animate.rs` runs [`run`] on lavapipe against the command line.

use spectralflow::gpu::backend::Backend;
use spectralflow::gpu::Gpu;
use spectralflow::pipeline::{self, AnimateRequest, Animator, MeshInput, Quiet};

/// What the host got: the skinned frames read back from its own buffer, and the library's.
pub struct Report {
    pub adapter: String,
    /// Per frame, the file's vertices as skinned into the host's buffer.
    pub host_frames: Vec<Vec<[f32; 3]>>,
    /// The animation's own frames (the exports'): the same to f32 rounding.
    pub frames: Vec<Vec<[f64; 3]>>,
}

/// Creates a device as a host does, animates `mesh` with `request` on it and skins the result
/// into a host-owned buffer.
pub fn run(
    mesh: &std::path::Path,
    request: &AnimateRequest,
) -> Result<Report, Box<dyn std::error::Error>> {
    // --- the host's own setup, as any wgpu application does it ---
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter =
        pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))?;
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("host device"),
        // What the engine publishes it needs, and what it can use where the adapter has it.
        required_features: Gpu::required_features()
            | (adapter.features() & Gpu::optional_features()),
        required_limits: Gpu::required_limits(),
        ..Default::default()
    }))?;

    // --- the engine borrows the device (the host keeps its own handles) ---
    let backend = Backend::host(Gpu::from_device(device.clone(), queue.clone()));
    let Backend::Gpu(gpu) = &backend else {
        unreachable!("a host device is a GPU backend")
    };
    let animator = Animator::load(pipeline::DEFAULT_MODEL.as_ref())?.with_alignments(
        pipeline::load_alignments(pipeline::DEFAULT_ALIGNMENT.as_ref())?,
    );
    let input = MeshInput::load(mesh)?;
    let animator = if animator.has_stored_alignment(&input.mesh) {
        animator
    } else {
        animator.with_descriptor(pipeline::descriptor(None)?)
    };
    let animation = animator.animate(&input, request, &backend, &Quiet)?;

    // --- skinned into the host's buffer, then read back by the host ---
    let skin = animation.skin_data();
    let n = skin.rest.len();
    let stride = spectralflow::gpu::skin::frame_stride(n);
    let size = (skin.frames * stride * 4) as u64;
    let host_buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("host: skinned frames"),
        size,
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::VERTEX
            | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    });
    spectralflow::gpu::skin::skin_into(gpu, &skin.input(), &host_buffer)?;
    let staging = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("host: readback"),
        size,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut enc = device.create_command_encoder(&Default::default());
    enc.copy_buffer_to_buffer(&host_buffer, 0, &staging, 0, size);
    queue.submit([enc.finish()]);
    let (tx, rx) = std::sync::mpsc::channel();
    staging
        .slice(..)
        .map_async(wgpu::MapMode::Read, move |r| tx.send(r).unwrap_or(()));
    device.poll(wgpu::PollType::wait_indefinitely())?;
    rx.recv()??;
    let flat: Vec<f32> = {
        let view = staging
            .slice(..)
            .get_mapped_range()
            .map_err(|e| format!("mapping the readback: {e:?}"))?;
        bytemuck::cast_slice(&view).to_vec()
    };
    staging.unmap();
    let host_frames = (0..skin.frames)
        .map(|f| {
            (0..n)
                .map(|v| [0, 1, 2].map(|c| flat[f * stride + 3 * v + c]))
                .collect()
        })
        .collect();
    Ok(Report {
        adapter: adapter.get_info().name,
        host_frames,
        frames: animation.frames,
    })
}

#[allow(dead_code)]
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let mesh = args
        .get(1)
        .map(String::as_str)
        .unwrap_or(pipeline::DEFAULT_MESH);
    let request = AnimateRequest::new(args.get(2).map(String::as_str).unwrap_or("walk"));
    let report = run(mesh.as_ref(), &request)?;
    let worst = report
        .host_frames
        .iter()
        .flatten()
        .zip(report.frames.iter().flatten())
        .flat_map(|(a, b)| (0..3).map(move |c| (a[c] as f64 - b[c]).abs()))
        .fold(0.0, f64::max);
    println!("host device on {}: {} frames × {} vertices skinned into the host's buffer; max |host − library| = {worst:.2e}", report.adapter, report.host_frames.len(), report.host_frames.first().map_or(0, Vec::len));
    Ok(())
}
