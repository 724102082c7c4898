# The default scene: a dam break in a 1 m cube. A column of water 0.4 m long and 0.6 m high,
# across the full depth, collapses and runs up the far wall. Small enough (32^3, ~63k particles)
# to finish on a 2-core CPU in under two minutes: `python -m foam_warp.run scenes/dam_break.yaml`.
version: 1
name: dam_break
seed: 0
time: {dt: 0.016666667, fps: 30, frames: 48, cfl: 3.0}   # two steps per frame
domain: {lower: [0, 0, 0], upper: [1, 1, 1], resolution: 32}
fluid:
  transfer: flip
  flip_ratio: 0.97
  particles_per_cell: 8
  gravity: [0, -9.81, 0]
  blocks: [{shape: box, lower: [0, 0, 0], upper: [0.4, 0.6, 1.0]}]
pressure: {preconditioner: mg, tolerance: 1.0e-4, max_iterations: 200}
camera: {position: [0.5, 0.95, 2.5], look_at: [0.5, 0.35, 0.5], up: [0, 1, 0], fov_deg: 45, near: 0.05, far: 20}
screen: {resolution: [200, 150], spacing: 2.0, particle_radius: null, filter: {alpha: 12.0, eta: 0.05, max_size: 15}}
foam: {enabled: true, max_particles: 200000}   # a capacity sized for the CPU (200k x 2 slots), not an emission factor
denoiser: {kind: adaptive}
output: {dir: out/dam_break, usd: true, maps: false, preview: false}
