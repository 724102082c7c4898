# Still water 0.3 m deep in a 0.5 m box: nothing should move (hydrostatic rest).
version: 1
name: tank_rest
seed: 0
time: {dt: 0.016666667, fps: 30, frames: 30, cfl: 1.0}
domain: {lower: [0, 0, 0], upper: [0.5, 0.5, 0.5], resolution: 16}
fluid:
  particles_per_cell: 8
  blocks: [{shape: box, lower: [0, 0, 0], upper: [0.5, 0.3, 0.5]}]
pressure: {preconditioner: mg, tolerance: 1.0e-5, max_iterations: 200}
camera: {position: [0.25, 0.6, 1.3], look_at: [0.25, 0.15, 0.25], fov_deg: 45}
screen: {resolution: [100, 75], spacing: 2.0}
foam: {enabled: true}   # still water: the foam defaults emit none (benchmarks/foam_defaults.py)
denoiser: {kind: none}
output: {dir: out/tank_rest}
