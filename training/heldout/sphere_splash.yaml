# Held-out evaluation scene (training/heldout/, never used for training; scenes/*.yaml are the
# training data): a block of water dropped from 0.35 m onto a static sphere standing in a shallow
# pool. The block splits over the sphere and splashes into the pool within the first 0.5 s.
# Evaluated with `--set domain.resolution=80 --frames 30`
# (README, "Held-out scenes and the issue-14 criteria").
version: 1
name: heldout_sphere_splash
seed: 0
time: {dt: 0.006, fps: 30, frames: 30, cfl: 2.0}
domain: {lower: [0, 0, 0], upper: [1.0, 0.8, 1.0], resolution: 80}
fluid:
  transfer: flip
  flip_ratio: 0.97
  particles_per_cell: 4
  blocks:
    - {shape: box, lower: [0, 0, 0], upper: [1.0, 0.07, 1.0]}
    - {shape: box, lower: [0.33, 0.42, 0.33], upper: [0.67, 0.66, 0.67]}
pressure: {preconditioner: mg, tolerance: 1.0e-4, max_iterations: 200}
solids:
  - {name: ball, shape: sphere, center: [0.5, 0.14, 0.5], radius: 0.14}
camera: {position: [0.5, 1.15, 1.9], look_at: [0.5, 0.15, 0.5], up: [0, 1, 0], fov_deg: 45, near: 0.05, far: 20}
screen: {resolution: [400, 300], spacing: 2.0, particle_radius: null, filter: {alpha: 12.0, eta: 0.05, max_size: 15}}
foam: {enabled: true}
denoiser: {kind: network, checkpoint: default}
output: {dir: out/heldout_sphere_splash, usd: true}
