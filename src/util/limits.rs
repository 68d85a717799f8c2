//! Every bound the readers and the pipeline put on what a file or a request may make them
//! allocate or compute, in one place (issue [robust]). Each is documented where it is
//! enforced; raising one is a change here.

/// The largest external buffer or image file a glTF document may name
/// (`mesh::io::gltf_check::read_external`; the shared assets are under 2 MB).
pub const MAX_GLTF_EXTERNAL_BYTES: u64 = 1 << 30;

/// glTF accessors without a buffer view are all zeros the reader materializes: at most this
/// many elements.
pub const MAX_GLTF_VIEWLESS_ELEMENTS: u64 = 1 << 24;

/// The default cap on a gzip'd mesh's inflated size (256 MiB, an OBJ of about 5 million vertices);
/// `SPECTRALFLOW_MAX_INFLATED` overrides it (`mesh::io::max_inflated_bytes`).
pub const DEFAULT_MAX_INFLATED_BYTES: u64 = 256 << 20;

/// The most corners a polygon of an OBJ, OFF or PLY file may have: it is fan-triangulated,
/// and a fan of a huge polygon is slivers the eigensolver cannot resolve (a 100,000-sided face
/// once ran 42 s to a basis with residual 2.7e3). Larger polygons are refused: triangulate
/// them first.
pub const MAX_POLYGON_CORNERS: usize = 1024;

/// The deepest nesting of containers a `.pth` pickle may build (a state dict needs 4–6).
pub const MAX_PICKLE_DEPTH: u32 = 64;

/// Values a pickle may build per byte of pickle (plus [`PICKLE_VALUES_BASE`]): memo fetches
/// copy, so a small pickle could otherwise inflate without bound.
pub const PICKLE_VALUES_PER_BYTE: usize = 4;
pub const PICKLE_VALUES_BASE: usize = 1 << 16;

/// A deflated ZIP member expands at most this much (deflate's own limit).
pub const MAX_DEFLATE_RATIO: u128 = 1032;

/// A denoiser's noise schedule has at most this many steps.
pub const MAX_SCHEDULE_STEPS: u64 = 100_000;

/// Frames one rollout draws (`denoiser::diffusion::MAX_FRAMES`: 42 windows, 33 s at 30 fps).
pub const MAX_FRAMES: usize = 1000;

/// The largest classifier-free guidance scale a request may ask for (`pipeline::MAX_GUIDANCE`).
pub const MAX_GUIDANCE: f64 = 20.0;
