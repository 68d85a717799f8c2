// preview.wgsl — the headless preview renderer (`src/animate/preview.rs`).
//
// Draws the animated mesh and a ground plane, one frame per render pass.
// Bindings:
//   @group(0) @binding(0) uniform View { view_proj: mat4x4<f32>, light: vec4<f32>, ground: vec4<f32> }
//       view_proj: world → clip (wgpu depth 0..1); light.xyz: unit direction towards the light;
//       ground: (checker cell size, y of the plane, 0, 0).
// Vertex buffer 0: vec4<f32> per vertex — xyz world position, w = 0 for the mesh, 1 for the ground.
// Index buffer: u32 triangles. Output: one rgba8unorm colour target and a depth32float target.
// Dispatch: a render pipeline, not a compute one — one render pass per frame, one draw_indexed
// over the mesh's triangles and the ground's two.
// Shading: flat per-triangle normals from screen-space derivatives of the world position, a
// two-sided Lambert term plus ambient; the ground is a two-tone checker fading out with distance.

struct View {
    view_proj: mat4x4<f32>,
    light: vec4<f32>,
    ground: vec4<f32>,
}

@group(0) @binding(0) var<uniform> view: View;

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) kind: f32,
}

@vertex
fn vs_main(@location(0) p: vec4<f32>) -> VsOut {
    var o: VsOut;
    o.clip = view.view_proj * vec4<f32>(p.xyz, 1.0);
    o.world = p.xyz;
    o.kind = p.w;
    return o;
}

@fragment
fn fs_main(i: VsOut) -> @location(0) vec4<f32> {
    if (i.kind > 0.5) {
        let cell = view.ground.x;
        let c = floor(i.world.x / cell) + floor(i.world.z / cell);
        let odd = abs(c - 2.0 * floor(c / 2.0));
        let base = mix(vec3<f32>(0.78, 0.80, 0.82), vec3<f32>(0.66, 0.68, 0.71), odd);
        return vec4<f32>(base, 1.0);
    }
    let n = normalize(cross(dpdx(i.world), dpdy(i.world)));
    let lambert = abs(dot(n, view.light.xyz));
    let albedo = vec3<f32>(0.86, 0.55, 0.30);
    return vec4<f32>(albedo * (0.25 + 0.75 * lambert), 1.0);
}
