//! Embedding: a host (a renderer, a game engine) that already owns a `wgpu::Device` hands it to
//! spectralflow, which borrows it rather than creating its own, then runs a kernel on it.
//!
//! `cargo run --release --example embed_host_device`

use spectralflow::gpu::{spmm, Gpu};

fn main() {
    // --- the host's own setup, as any wgpu application does it ---
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter =
        pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
            .expect("an adapter");
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("host device"),
        // The host includes what the engine publishes it needs, and what it can use where the
        // adapter has it (subgroups, for the kernels' subgroup variants).
        required_features: Gpu::required_features()
            | (adapter.features() & Gpu::optional_features()),
        required_limits: Gpu::required_limits(),
        ..Default::default()
    }))
    .expect("a device");
    println!("host device on {}", adapter.get_info().name);

    // --- the engine borrows it ---
    let gpu = Gpu::from_device(device, queue);
    println!(
        "engine on {} (subgroup variants: {})",
        gpu.adapter, gpu.subgroups
    );
    let (v, f) = spectralflow::mesh::shapes::icosphere(3);
    let ops = spectralflow::laplacian::Operators::from_parts(&v, &f, &Default::default());
    let x: Vec<f32> = v.iter().flat_map(|p| p.map(|c| c as f32)).collect();
    let a = spmm::GpuCsr::upload(&gpu, &ops.laplacian);
    // Nine columns (xyz of three poses) take the subgroup kernel where the device has them.
    let x: Vec<f32> = x
        .chunks(3)
        .flat_map(|p| [p[0], p[1], p[2], 2.0 * p[0], p[1], p[2], p[0], p[1], -p[2]])
        .collect();
    let y = spmm::run(&gpu, &a, &x, 9).expect("csr_spmm");
    println!("kernel: {:?}", spmm::SpmmKernel::default_for(&gpu, 9));
    // The same product on the CPU reference.
    let xm = faer::Mat::<f64>::from_fn(v.len(), 9, |i, c| x[9 * i + c] as f64);
    let mut ym = faer::Mat::<f64>::zeros(v.len(), 9);
    ops.laplacian.mul_dense(xm.as_ref(), ym.as_mut());
    let worst = (0..v.len())
        .flat_map(|i| (0..9).map(move |c| (i, c)))
        .map(|(i, c)| (y[9 * i + c] as f64 - ym[(i, c)]).abs())
        .fold(0.0, f64::max);
    println!(
        "L·X (three poses) of {} vertices on the host's device: max |GPU − CPU| = {worst:.2e}",
        v.len()
    );
}
