# dog: a balloon-dog silhouette with several grey levels, 500 x 500 mm, 4 robots, 15 min (image drawn by make_images.py)
version: 1
name: dog
workpiece: {width_mm: 500, height_mm: 500}
target:
  image: dog.png             # dark = dense; body darkest, legs lightest
  invert: false
  gamma: 1.0
  blur_mm: 2.0
  floor: 0.02
  place_mm: [0, 0, 500, 500]
safe_region:
  polygon: [[40, 40], [460, 40], [460, 460], [40, 460]]
  holes: []
  margin_mm: 2.0
robots:
  count: 4
  diameter_mm: 75
  wheel_base_mm: 29.6
  max_wheel_speed_mm_s: 75
  max_accel_mm_s2: 200
  tool_offset_mm: [0, 0]
  start: [[60, 60, 0], [440, 60, 90], [440, 440, 180], [60, 440, 270]]   # one per corner, facing along the edge
dimpling:
  rate_hz: 3.9
  dimple_diameter_mm: 0.17
  duration_s: 900
plan:
  communication: full
  fourier_terms: 24
  timestep_s: 0.2
  horizon_s: 2.0
  execute_s: 1.0
  seed: 1
acceptance:
  max_ergodic_metric: 0.03   # more detail than the club, so a looser bound
  min_safe_margin_mm: 0.0
