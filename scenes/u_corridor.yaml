# The paper's U-shaped corridor (Figs 16, 22B): a dam break and a nozzle send water along one leg of
# a U-shaped channel (a triangle mesh), around the bend and back along the other leg.
# Departure from the defaults (docs/paper.md): foam.rate 8e6. The paper gives this scene no count;
# its other scenes hold 0.3-1.3 foam particles per water particle at their peak, and at the default
# 1e6 the network run peaked at 0.078 (72,500 for 935k water), so the rate is 8 times the default.
version: 1
name: u_corridor
seed: 0
time: {dt: 0.006, fps: 30, frames: 150, cfl: 2.0}
domain: {lower: [0, 0, 0], upper: [1.1, 0.5, 0.6], resolution: 150}
fluid:
  transfer: flip
  flip_ratio: 0.97
  particles_per_cell: 8
  blocks: [{shape: box, lower: [0.06, 0.0, 0.33], upper: [0.34, 0.2, 0.51]}]
pressure: {preconditioner: mg, tolerance: 1.0e-4, max_iterations: 200}
solids:
  - {name: channel, shape: mesh, path: meshes/u_channel.obj, center: [0.55, 0.0, 0.3]}
emitters:
  - {shape: nozzle, center: [0.1, 0.12, 0.42], radius: 0.05, velocity: [1.5, 0.0, 0.0], rate: 0.012,
     start: 0.0, stop: 3.0}
camera: {position: [0.55, 1.2, 1.5], look_at: [0.55, 0.05, 0.3], up: [0, 1, 0], fov_deg: 45, near: 0.05, far: 20}
screen: {resolution: [400, 300], spacing: 2.0, particle_radius: null, filter: {alpha: 12.0, eta: 0.05, max_size: 15}}
foam: {enabled: true, rate: 8.0e6}
denoiser: {kind: network, checkpoint: default}
output: {dir: out/u_corridor, usd: true}
