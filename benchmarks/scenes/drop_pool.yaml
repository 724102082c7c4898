# A 20 cm block of water dropped 44 cm into a 4 cm pool: free fall for 0.30 s, then the impact.
# Foam-physics check (benchmarks/foam_defaults.py, tests/test_foam_free_fall.py): no foam while
# the block falls, foam once it strikes the pool.
version: 1
name: drop_pool
seed: 0
time: {dt: 0.0166666667, fps: 30, frames: 16, cfl: 3.0}
domain: {lower: [0, 0, 0], upper: [0.6, 0.8, 0.6], resolution: 32}
fluid:
  particles_per_cell: 8
  blocks:
    - {shape: box, lower: [0, 0, 0], upper: [0.6, 0.04, 0.6]}
    - {shape: box, lower: [0.2, 0.48, 0.2], upper: [0.4, 0.68, 0.4]}
camera: {position: [0.3, 0.5, 2.0], look_at: [0.3, 0.35, 0.3], up: [0, 1, 0], fov_deg: 40, near: 0.05, far: 20}
screen: {resolution: [200, 150], spacing: 2.0}
foam: {enabled: true}
denoiser: {kind: adaptive}
output: {dir: out/drop_pool, usd: false}
