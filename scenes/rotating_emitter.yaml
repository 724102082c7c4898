# The paper's rotating emitter (Fig 14): a nozzle in the air turns about the vertical axis and
# pours into a shallow pool.
# Departure from the defaults (docs/paper.md): foam.rate 3.3e7. The paper reports counts (Table 3:
# 1.1-1.8M foam for 2.5M water), not its generator's rate; at the default 1e6 the network run made
# 42,000 at most (1.5M water), so the rate is 33 times the default.
version: 1
name: rotating_emitter
seed: 0
time: {dt: 0.006, fps: 30, frames: 150, cfl: 2.0}
domain: {lower: [0, 0, 0], upper: [1.0, 1.0, 1.0], resolution: 150}
fluid:
  transfer: flip
  flip_ratio: 0.97
  particles_per_cell: 4
  blocks: [{shape: box, lower: [0, 0, 0], upper: [1.0, 0.08, 1.0]}]
pressure: {preconditioner: mg, tolerance: 1.0e-4, max_iterations: 200}
emitters:
  - {shape: nozzle, center: [0.5, 0.7, 0.5], radius: 0.04, velocity: [1.6, -0.4, 0.0], rate: 0.008,
     start: 0.0, stop: 4.0,
     motion: {type: rotate, axis: [0, 1, 0], pivot: [0.5, 0.7, 0.5], angular_velocity: 1.5}}
camera: {position: [0.5, 1.3, 2.1], look_at: [0.5, 0.2, 0.5], up: [0, 1, 0], fov_deg: 45, near: 0.05, far: 20}
screen: {resolution: [400, 300], spacing: 2.0, particle_radius: null, filter: {alpha: 12.0, eta: 0.05, max_size: 15}}
foam: {enabled: true, rate: 3.3e7}
denoiser: {kind: network, checkpoint: default}
output: {dir: out/rotating_emitter, usd: true}
