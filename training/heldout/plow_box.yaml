# Held-out evaluation scene (training/heldout/, never used for training; scenes/*.yaml are the
# training data): a box, yawed 30 degrees like a plough blade, is keyframed through a pool 0.12 m
# deep at 1 m/s for 0.6 s, pushing a bow wave ahead of it, and stops; the wave runs up a
# static ramp (a wedge mesh, training/heldout/meshes/ramp.obj) against the far wall.
# Evaluated with `--set domain.resolution=80 --frames 30`
# (README, "Held-out scenes and the issue-14 criteria").
version: 1
name: heldout_plow_box
seed: 0
time: {dt: 0.006, fps: 30, frames: 30, cfl: 2.0}
domain: {lower: [0, 0, 0], upper: [1.2, 0.5, 0.8], resolution: 80}
fluid:
  transfer: flip
  flip_ratio: 0.97
  particles_per_cell: 4
  blocks: [{shape: box, lower: [0, 0, 0], upper: [1.2, 0.12, 0.8]}]
pressure: {preconditioner: mg, tolerance: 1.0e-4, max_iterations: 200}
solids:
  - name: blade
    shape: box
    size: [0.06, 0.22, 0.36]
    motion:
      type: keyframes
      keyframes:
        - {time: 0.0, position: [0.15, 0.11, 0.4], rotation_deg: [0, 30, 0]}
        - {time: 0.6, position: [0.75, 0.11, 0.4], rotation_deg: [0, 30, 0]}
  - {name: ramp, shape: mesh, path: meshes/ramp.obj, center: [1.05, 0.0, 0.4]}
camera: {position: [0.6, 1.0, 1.7], look_at: [0.6, 0.08, 0.4], up: [0, 1, 0], fov_deg: 45, near: 0.05, far: 20}
screen: {resolution: [400, 300], spacing: 2.0, particle_radius: null, filter: {alpha: 12.0, eta: 0.05, max_size: 15}}
foam: {enabled: true}
denoiser: {kind: network, checkpoint: default}
output: {dir: out/heldout_plow_box, usd: true}
