# The paper's tornado (Figs 15, 22A): a vortex force F = s (axis x r) / (|r|^2 + eps)^2 about a
# vertical axis through the tank's centre (the paper's F = (-y, x, 0) / (x^2 + y^2)^2 with its
# axis along our y) spins the water into a funnel.
# Departure from the defaults (docs/paper.md): foam.rate 2.6e6. The paper reports counts (Table 4,
# row 22A: 753,895 at most, 221,483 a frame on average), not its generator's rate; at the default 1e6
# the network run made 184,800 at most and 132,000 on average, and 2.6 times the rate puts both
# within a factor of 2 (our count peaks less sharply than the paper's).
version: 1
name: tornado
seed: 0
time: {dt: 0.006, fps: 30, frames: 180, cfl: 2.0}
domain: {lower: [0, 0, 0], upper: [1.0, 0.8, 1.0], resolution: 150}
fluid:
  transfer: flip
  flip_ratio: 0.97
  particles_per_cell: 2
  blocks: [{shape: box, lower: [0, 0, 0], upper: [1.0, 0.25, 1.0]}]
pressure: {preconditioner: mg, tolerance: 1.0e-4, max_iterations: 200}
forces:
  - {type: vortex, center: [0.5, 0.0, 0.5], axis: [0, 1, 0], strength: 0.03, softening: 0.01}
camera: {position: [0.5, 1.2, 2.0], look_at: [0.5, 0.15, 0.5], up: [0, 1, 0], fov_deg: 45, near: 0.05, far: 20}
screen: {resolution: [400, 300], spacing: 2.0, particle_radius: null, filter: {alpha: 12.0, eta: 0.05, max_size: 15}}
foam: {enabled: true, rate: 2.6e6}
denoiser: {kind: network, checkpoint: default}
output: {dir: out/tornado, usd: true}
