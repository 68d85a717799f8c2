//! A headless preview of an animation (`shaders/preview.wgsl`): each frame rendered with wgpu
//! (lavapipe works) — flat-shaded mesh, a checkered ground plane under the lowest point of the
//! whole motion, a camera framing the bounding sphere of every frame from a fixed three-quarter
//! side view (+y up, as the template's frame) — at twice the size and box-filtered down, then
//! written as a looping animated GIF. Where no adapter exists at all, [`super::raster`] draws
//! the same picture on the CPU.

use std::path::Path;

use glam::{Mat4, Vec3};

use crate::gpu::backend::Backend;
use crate::gpu::{Gpu, GpuError};

const SHADER: &str = include_str!("../../shaders/preview.wgsl");
/// The clear colour (RGB bytes).
pub const BACKGROUND: [u8; 3] = [244, 244, 240];

/// How a preview is rendered.
#[derive(Clone, Debug)]
pub struct PreviewOptions {
    pub width: u32,
    pub height: u32,
    /// Draw the ground plane.
    pub ground: bool,
}

impl Default for PreviewOptions {
    fn default() -> Self {
        Self {
            width: 480,
            height: 320,
            ground: true,
        }
    }
}

/// The bounding box of every frame.
fn bounds(frames: &[Vec<[f64; 3]>]) -> (Vec3, Vec3) {
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for p in frames.iter().flatten() {
        let v = Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32);
        lo = lo.min(v);
        hi = hi.max(v);
    }
    (lo, hi)
}

/// The camera: world → clip for frames `frames` (all of them stay in view), and the light.
pub fn camera(frames: &[Vec<[f64; 3]>], aspect: f32) -> (Mat4, Vec3) {
    let (lo, hi) = bounds(frames);
    let center = 0.5 * (lo + hi);
    let radius = (0.5 * (hi - lo).length()).max(1e-6);
    let fov = 35f32.to_radians();
    // Distance at which the bounding sphere fits the narrower field of view.
    let half = if aspect >= 1.0 {
        fov * 0.5
    } else {
        ((fov * 0.5).tan() * aspect).atan()
    };
    let dist = radius / half.sin() * 1.02;
    let dir = Vec3::new(1.0, 0.42, 0.62).normalize();
    let eye = center + dir * dist;
    let view = Mat4::look_at_rh(eye, center, Vec3::Y);
    let proj = Mat4::perspective_rh(
        fov,
        aspect,
        (dist - 2.5 * radius).max(dist * 0.01),
        dist + 2.5 * radius,
    );
    (proj * view, Vec3::new(0.4, 1.0, 0.55).normalize())
}

/// The ground plane: a square under the lowest point of the whole motion, 2.5 radii of its
/// bounding sphere around its centre, and the checker's cell size.
pub(crate) fn ground(frames: &[Vec<[f64; 3]>]) -> ([Vec3; 4], f32) {
    let (lo, hi) = bounds(frames);
    let radius = 0.5 * (hi - lo).length();
    let (cx, cz) = (0.5 * (lo.x + hi.x), 0.5 * (lo.z + hi.z));
    let r = 2.5 * radius;
    (
        [
            Vec3::new(cx - r, lo.y, cz - r),
            Vec3::new(cx + r, lo.y, cz - r),
            Vec3::new(cx + r, lo.y, cz + r),
            Vec3::new(cx - r, lo.y, cz + r),
        ],
        (radius / 4.0).max(1e-6),
    )
}

/// Renders every frame (positions in a +y-up frame, `triangles` over them) to RGBA8 images of
/// `opts.width × opts.height`.
pub fn render_frames(
    gpu: &Gpu,
    frames: &[Vec<[f64; 3]>],
    triangles: &[[u32; 3]],
    opts: &PreviewOptions,
) -> Result<Vec<Vec<u8>>, GpuError> {
    if let Some(detail) = shape_error(frames, triangles) {
        return Err(GpuError::Shape {
            op: "preview",
            detail,
        });
    }
    let n = frames[0].len();
    let (w, h) = (opts.width * 2, opts.height * 2);
    let (view_proj, light) = camera(frames, w as f32 / h as f32);
    let (corners, cell) = ground(frames);
    let ground_y = corners[0].y;
    let ground = corners.map(|c| [c.x, c.y, c.z, 1.0]);
    let mut indices: Vec<u32> = triangles.iter().flatten().copied().collect();
    if opts.ground {
        let b = n as u32;
        indices.extend_from_slice(&[b, b + 2, b + 1, b, b + 3, b + 2]);
    }
    let dev = &gpu.device;
    use wgpu::util::DeviceExt;
    let vbuf = dev.create_buffer(&wgpu::BufferDescriptor {
        label: Some("preview.vertices"),
        size: ((n + 4) * 16) as u64,
        usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let ibuf = dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("preview.indices"),
        contents: bytemuck::cast_slice(&indices),
        usage: wgpu::BufferUsages::INDEX,
    });
    let mut uni = [0f32; 24];
    uni[..16].copy_from_slice(&view_proj.to_cols_array());
    uni[16..19].copy_from_slice(&light.to_array());
    uni[20] = cell;
    uni[21] = ground_y;
    let ubuf = dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("preview.view"),
        contents: bytemuck::cast_slice(&uni),
        usage: wgpu::BufferUsages::UNIFORM,
    });
    let format = wgpu::TextureFormat::Rgba8Unorm;
    let scope = dev.push_error_scope(wgpu::ErrorFilter::Validation);
    let module = dev.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("preview"),
        source: wgpu::ShaderSource::Wgsl(SHADER.into()),
    });
    let pipeline = dev.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("preview"),
        layout: None,
        vertex: wgpu::VertexState {
            module: &module,
            entry_point: Some("vs_main"),
            compilation_options: Default::default(),
            buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: 16,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &wgpu::vertex_attr_array![0 => Float32x4],
            })],
        },
        primitive: wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            cull_mode: None,
            ..Default::default()
        },
        depth_stencil: Some(wgpu::DepthStencilState {
            format: wgpu::TextureFormat::Depth32Float,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Less),
            stencil: Default::default(),
            bias: Default::default(),
        }),
        multisample: Default::default(),
        fragment: Some(wgpu::FragmentState {
            module: &module,
            entry_point: Some("fs_main"),
            compilation_options: Default::default(),
            targets: &[Some(wgpu::ColorTargetState {
                format,
                blend: None,
                write_mask: wgpu::ColorWrites::ALL,
            })],
        }),
        multiview_mask: None,
        cache: None,
    });
    if let Some(e) = pollster::block_on(scope.pop()) {
        return Err(GpuError::Kernel {
            kernel: "preview",
            reason: e.to_string(),
        });
    }
    let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("preview"),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &[wgpu::BindGroupEntry {
            binding: 0,
            resource: ubuf.as_entire_binding(),
        }],
    });
    let size = wgpu::Extent3d {
        width: w,
        height: h,
        depth_or_array_layers: 1,
    };
    let tex = |label: &str, format: wgpu::TextureFormat, usage: wgpu::TextureUsages| {
        dev.create_texture(&wgpu::TextureDescriptor {
            label: Some(label),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage,
            view_formats: &[],
        })
    };
    let color = tex(
        "preview.color",
        format,
        wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
    );
    let depth = tex(
        "preview.depth",
        wgpu::TextureFormat::Depth32Float,
        wgpu::TextureUsages::RENDER_ATTACHMENT,
    );
    let (cview, dview) = (
        color.create_view(&Default::default()),
        depth.create_view(&Default::default()),
    );
    let row = (w * 4).div_ceil(256) * 256;
    let staging = dev.create_buffer(&wgpu::BufferDescriptor {
        label: Some("preview.readback"),
        size: (row * h) as u64,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    // A unorm target stores bytes / 255.
    let bg = BACKGROUND.map(|c| c as f64 / 255.0);
    let mut out = Vec::with_capacity(frames.len());
    for f in frames {
        let mut verts: Vec<[f32; 4]> = f
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32, 0.0])
            .collect();
        verts.extend_from_slice(&ground);
        gpu.queue
            .write_buffer(&vbuf, 0, bytemuck::cast_slice(&verts));
        let mut enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("preview"),
        });
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("preview"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &cview,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: bg[0],
                            g: bg[1],
                            b: bg[2],
                            a: 1.0,
                        }),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &dview,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.set_vertex_buffer(0, vbuf.slice(..));
            pass.set_index_buffer(ibuf.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..indices.len() as u32, 0, 0..1);
        }
        enc.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &color,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &staging,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: Some(h),
                },
            },
            size,
        );
        gpu.queue.submit([enc.finish()]);
        let img = gpu.map_read("preview", &staging, |data| {
            downsample_2x(
                data,
                row as usize,
                opts.width as usize,
                opts.height as usize,
            )
        })?;
        out.push(img);
    }
    Ok(out)
}

/// Why `frames` and `triangles` cannot be drawn (no frames, frames of different sizes, or an
/// index past the vertices), or `None`.
pub(crate) fn shape_error(frames: &[Vec<[f64; 3]>], triangles: &[[u32; 3]]) -> Option<String> {
    let n = frames.first().map(|f| f.len()).unwrap_or(0);
    (n == 0
        || frames.iter().any(|f| f.len() != n)
        || triangles.iter().flatten().any(|&v| v as usize >= n))
    .then(|| {
        format!(
            "{} frames of {n} vertices, triangles must index them",
            frames.len()
        )
    })
}

/// The 2 × 2 box filter from the double-size render (RGBA8 rows of `row` bytes) to a `ow × oh`
/// image, rounding to nearest: the last step of both renderers.
pub(crate) fn downsample_2x(data: &[u8], row: usize, ow: usize, oh: usize) -> Vec<u8> {
    let mut img = vec![0u8; ow * oh * 4];
    for y in 0..oh {
        for x in 0..ow {
            for c in 0..4 {
                let at =
                    |dx: usize, dy: usize| data[(2 * y + dy) * row + (2 * x + dx) * 4 + c] as u32;
                img[(y * ow + x) * 4 + c] =
                    ((at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1) + 2) / 4) as u8;
            }
        }
    }
    img
}

/// Why a preview could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PreviewError {
    #[error("the preview needs a wgpu adapter (Mesa lavapipe works without a GPU): {0}")]
    Gpu(#[from] GpuError),
    #[error("{0}")]
    Encode(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// What drew a preview: a wgpu adapter (`shaders/preview.wgsl`), or the CPU rasterizer
/// ([`super::raster`]) on a machine with none.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Renderer {
    Gpu,
    Cpu,
}

/// Renders `frames` with the backend's device, or a device opened for it when the backend is
/// the CPU, or — when no adapter exists at all — the CPU rasterizer.
fn render(
    backend: &Backend,
    frames: &[Vec<[f64; 3]>],
    triangles: &[[u32; 3]],
    opts: &PreviewOptions,
) -> Result<(Vec<Vec<u8>>, Renderer), PreviewError> {
    let owned;
    let gpu = match backend {
        Backend::Gpu(g) => g.as_ref(),
        Backend::Cpu => match Gpu::new() {
            Ok(g) => {
                owned = g;
                &owned
            }
            Err(_) => {
                if let Some(detail) = shape_error(frames, triangles) {
                    return Err(PreviewError::Encode(detail));
                }
                return Ok((
                    super::raster::render_frames_cpu(frames, triangles, opts),
                    Renderer::Cpu,
                ));
            }
        },
    };
    Ok((render_frames(gpu, frames, triangles, opts)?, Renderer::Gpu))
}

/// Renders `frames` and writes them to `path`: a looping animated GIF at `fps` for `.gif`,
/// PNG frames `<stem>_0000.png`, … beside it for `.png`. Uses the backend's device, or opens
/// one when the backend is the CPU, or the CPU rasterizer where no adapter exists. Returns the
/// files written and what drew them.
pub fn render_preview(
    backend: &Backend,
    path: &Path,
    frames: &[Vec<[f64; 3]>],
    triangles: &[[u32; 3]],
    fps: f64,
) -> Result<(Vec<std::path::PathBuf>, Renderer), PreviewError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    if ext != "gif" && ext != "png" {
        return Err(PreviewError::Encode(
            "the preview must be a .gif (animated) or .png (one file per frame)".into(),
        ));
    }
    let opts = PreviewOptions::default();
    let (images, renderer) = render(backend, frames, triangles, &opts)?;
    if ext == "gif" {
        let bytes = encode_gif(&images, opts.width as u16, opts.height as u16, fps)?;
        crate::util::write::write_atomic(path, |w| w.write_all(&bytes))?;
        return Ok((vec![path.to_path_buf()], renderer));
    }
    let stem = path
        .file_stem()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned();
    let mut out = Vec::new();
    for (f, img) in images.iter().enumerate() {
        let p = path.with_file_name(format!("{stem}_{f:04}.png"));
        let bytes = encode_png(img, opts.width, opts.height)?;
        crate::util::write::write_atomic(&p, |w| w.write_all(&bytes))?;
        out.push(p);
    }
    Ok((out, renderer))
}

/// The frames a contact sheet of `count` tiles shows out of `frames`: evenly spaced, the first
/// and the last included (every frame when there are no more than `count`).
pub fn sheet_frames(frames: usize, count: usize) -> Vec<usize> {
    if frames == 0 || count == 0 {
        return Vec::new();
    }
    if frames <= count {
        return (0..frames).collect();
    }
    if count == 1 {
        return vec![0];
    }
    (0..count)
        .map(|i| (i * (frames - 1) + (count - 1) / 2) / (count - 1))
        .collect()
}

/// Lays RGBA8 tiles of `w × h` out in rows of `cols`, left to right, top to bottom, on the
/// background colour, with a one-pixel grey rule between tiles. Returns the image and its size.
pub fn tile(images: &[Vec<u8>], w: u32, h: u32, cols: u32) -> (Vec<u8>, u32, u32) {
    let cols = cols.max(1).min(images.len().max(1) as u32);
    let rows = (images.len() as u32).div_ceil(cols).max(1);
    let (sw, sh) = (cols * w + cols - 1, rows * h + rows - 1);
    let mut out = vec![0u8; (sw * sh * 4) as usize];
    for px in out.chunks_exact_mut(4) {
        px.copy_from_slice(&[200, 200, 196, 255]);
    }
    for (i, img) in images.iter().enumerate() {
        let (cx, cy) = ((i as u32 % cols) * (w + 1), (i as u32 / cols) * (h + 1));
        for y in 0..h {
            let src = &img[(y * w * 4) as usize..((y + 1) * w * 4) as usize];
            let at = (((cy + y) * sw + cx) * 4) as usize;
            out[at..at + src.len()].copy_from_slice(src);
        }
    }
    (out, sw, sh)
}

/// A contact sheet: `count` frames of the motion (evenly spaced, first and last included),
/// rendered with one camera for the whole motion, side by side in rows of `cols`, as one PNG at
/// `path` (written atomically). Returns the frame indices shown and what drew them.
pub fn render_sheet(
    backend: &Backend,
    path: &Path,
    frames: &[Vec<[f64; 3]>],
    triangles: &[[u32; 3]],
    count: usize,
    cols: u32,
) -> Result<(Vec<usize>, Renderer), PreviewError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    if ext != "png" {
        return Err(PreviewError::Encode(
            "the contact sheet must be a .png file".into(),
        ));
    }
    let shown = sheet_frames(frames.len(), count);
    let opts = PreviewOptions {
        width: 320,
        height: 240,
        ground: true,
    };
    // One camera for every frame of the motion: render them all, keep the shown ones.
    let (images, renderer) = render(backend, frames, triangles, &opts)?;
    let picked: Vec<Vec<u8>> = shown.iter().map(|&f| images[f].clone()).collect();
    let (img, w, h) = tile(&picked, opts.width, opts.height, cols);
    let bytes = encode_png(&img, w, h)?;
    crate::util::write::write_atomic(path, |f| f.write_all(&bytes))?;
    Ok((shown, renderer))
}

/// One RGBA8 image → PNG bytes.
pub fn encode_png(img: &[u8], w: u32, h: u32) -> Result<Vec<u8>, PreviewError> {
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w, h);
        enc.set_color(png::ColorType::Rgba);
        enc.set_depth(png::BitDepth::Eight);
        let err = |e: png::EncodingError| PreviewError::Encode(format!("PNG encoding: {e}"));
        let mut wr = enc.write_header().map_err(err)?;
        wr.write_image_data(img).map_err(err)?;
    }
    Ok(bytes)
}

/// RGBA8 frames → a looping GIF (per-frame NeuQuant palettes; delay rounded to 1/100 s).
pub fn encode_gif(images: &[Vec<u8>], w: u16, h: u16, fps: f64) -> Result<Vec<u8>, PreviewError> {
    let mut bytes = Vec::new();
    {
        let enc_err = |e: gif::EncodingError| PreviewError::Encode(format!("GIF encoding: {e}"));
        let mut enc = gif::Encoder::new(&mut bytes, w, h, &[]).map_err(enc_err)?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(enc_err)?;
        let delay = (100.0 / fps).round().clamp(2.0, 65535.0) as u16;
        for img in images {
            let mut rgba = img.clone();
            let mut frame = gif::Frame::from_rgba_speed(w, h, &mut rgba, 10);
            frame.delay = delay;
            enc.write_frame(&frame).map_err(enc_err)?;
        }
    }
    Ok(bytes)
}
