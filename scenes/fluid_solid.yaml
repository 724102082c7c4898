# The paper's fluid-solid interaction scene (Table 3 and Table 4, row 22B): 1.2M water particles,
# a solid of about 70 triangles, a 150^3-class grid, 400x300 maps, h = 2, dt = 0.006. The paper
# gives no geometry: here a column of water 0.5 m long and 0.6 m high collapses, runs along the
# tank and breaks on a low-poly pillar (scenes/meshes/pillar18.obj, 68 triangles), then washes
# back and forth around it.
# Departures from the defaults (docs/paper.md): foam.rate 1.1e7 and a capacity of 3M. The paper
# reports counts (Table 4, row 22B: 1,683,396 at most, 674,976 a frame on average), not its
# generator's rate; at the default 1e6 the network run made 127,300 at most and 73,500 on average,
# so the rate is 11 times the default; the capacity leaves room above the paper's peak.
version: 1
name: fluid_solid
seed: 0
time: {dt: 0.006, fps: 30, frames: 150, cfl: 2.0}
domain: {lower: [0, 0, 0], upper: [1.5, 0.8, 1.0], resolution: 150}
fluid:
  transfer: flip
  flip_ratio: 0.97
  particles_per_cell: 4
  blocks: [{shape: box, lower: [0, 0, 0], upper: [0.5, 0.6, 1.0]}]
pressure: {preconditioner: mg, tolerance: 1.0e-4, max_iterations: 200}
solids:
  - {name: pillar, shape: mesh, path: meshes/pillar18.obj, center: [1.0, 0.0, 0.5]}
camera: {position: [0.75, 1.2, 2.3], look_at: [0.75, 0.15, 0.5], up: [0, 1, 0], fov_deg: 45, near: 0.05, far: 20}
screen: {resolution: [400, 300], spacing: 2.0, particle_radius: null, filter: {alpha: 12.0, eta: 0.05, max_size: 15}}
foam: {enabled: true, rate: 1.1e7, max_particles: 3000000}
denoiser: {kind: network, checkpoint: default}
output: {dir: out/fluid_solid, usd: true}
