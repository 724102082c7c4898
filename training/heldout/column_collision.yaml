# Held-out evaluation scene (training/heldout/, never used for training; scenes/*.yaml are the
# training data): two water columns at the ends of a long tank collapse towards each other and
# collide head-on over a hump (a static cylinder 0.2 m thick lying across the tank on its floor).
# The fronts meet above the hump at about 0.4 s and throw up a sheet.
# Evaluated with `--set domain.resolution=80 --frames 30`
# (README, "Held-out scenes and the issue-14 criteria").
version: 1
name: heldout_column_collision
seed: 0
time: {dt: 0.006, fps: 30, frames: 30, cfl: 2.0}
domain: {lower: [0, 0, 0], upper: [1.4, 0.8, 0.5], resolution: 80}
fluid:
  transfer: flip
  flip_ratio: 0.97
  particles_per_cell: 4
  blocks:
    - {shape: box, lower: [0, 0, 0], upper: [0.28, 0.5, 0.5]}
    - {shape: box, lower: [1.12, 0, 0], upper: [1.4, 0.5, 0.5]}
pressure: {preconditioner: mg, tolerance: 1.0e-4, max_iterations: 200}
solids:
  - {name: hump, shape: cylinder, center: [0.7, 0.1, 0.25], radius: 0.1, height: 0.5, axis: [0, 0, 1]}
camera: {position: [0.7, 0.85, 1.7], look_at: [0.7, 0.2, 0.25], up: [0, 1, 0], fov_deg: 45, near: 0.05, far: 20}
screen: {resolution: [400, 300], spacing: 2.0, particle_radius: null, filter: {alpha: 12.0, eta: 0.05, max_size: 15}}
foam: {enabled: true}
denoiser: {kind: network, checkpoint: default}
output: {dir: out/heldout_column_collision, usd: true}
