# The paper's first scene (Figs 2, 12, 13, 21): two boxes rotating in opposite senses stir a tank.
# Paper scale (Table 3): ~1.7M water particles, 150^3-class grid, 400x300 maps, h = 2, dt = 0.006.
# Departures from the defaults, to show the paper's foam (docs/paper.md):
# - the boxes turn at 6 rad/s (1.2 m/s at their tips): the paper gives no speed, and its Figs 2 and 13
#   show them throwing spray; at 3 rad/s (0.6 m/s, under the Weber ramp's 1.04 m/s) the tank barely foams;
# - foam.rate 7.2e6: the paper reports counts (Table 4: 639,024 at most, 414,053 a frame on average),
#   not its generator's rate; at 6 rad/s and the default 1e6 the network run made 84,400 at most and
#   57,700 on average, so the rate is 7.2 times the default.
version: 1
name: two_boxes
seed: 0
time: {dt: 0.006, fps: 30, frames: 150, cfl: 2.0}
domain: {lower: [0, 0, 0], upper: [1.5, 1.0, 1.0], resolution: 150}
fluid:
  transfer: flip
  flip_ratio: 0.97
  particles_per_cell: 4
  gravity: [0, -9.81, 0]
  blocks: [{shape: box, lower: [0, 0, 0], upper: [1.5, 0.28, 1.0]}]
pressure: {preconditioner: mg, tolerance: 1.0e-4, max_iterations: 200}
solids:
  - {name: box_a, shape: box, center: [0.45, 0.25, 0.5], size: [0.1, 0.45, 0.4],
     motion: {type: rotate, axis: [0, 1, 0], angular_velocity: 6.0}}
  - {name: box_b, shape: box, center: [1.05, 0.25, 0.5], size: [0.1, 0.45, 0.4],
     motion: {type: rotate, axis: [0, 1, 0], angular_velocity: -6.0}}
camera: {position: [0.75, 1.35, 2.3], look_at: [0.75, 0.15, 0.5], up: [0, 1, 0], fov_deg: 45, near: 0.05, far: 20}
screen: {resolution: [400, 300], spacing: 2.0, particle_radius: null, filter: {alpha: 12.0, eta: 0.05, max_size: 15}}
foam: {enabled: true, rate: 7.2e6}
denoiser: {kind: network, checkpoint: default}
output: {dir: out/two_boxes, usd: true, maps: false, preview: false}
