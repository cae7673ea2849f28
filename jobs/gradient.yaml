# gradient: the friction sample, 1 robot, density high on the left to low on the right over a 50 x 50 mm square in the middle of a 200 x 200 mm sheet, 100 min
version: 1
name: gradient
workpiece: {width_mm: 200, height_mm: 200}
target:
  # direction_deg is the direction in which density increases: 180 deg points to -x,
  # so density increases towards 180 deg (the left), from low at the right edge to high at the left.
  gradient: {direction_deg: 180, low: 0.1, high: 1.0}
  place_mm: [75, 75, 125, 125]   # the ramp spans the safe square, not the whole sheet
safe_region:
  polygon: [[75, 75], [125, 75], [125, 125], [75, 125]]   # the 50 x 50 mm square in the middle
  holes: []
  margin_mm: 2.0
robots:
  count: 1
  diameter_mm: 75
  wheel_base_mm: 29.6
  max_wheel_speed_mm_s: 75
  max_accel_mm_s2: 200
  tool_offset_mm: [0, 0]
  start: [[100, 100, 0]]     # tool over the centre of the square
dimpling:
  rate_hz: 3.9
  dimple_diameter_mm: 0.17
  duration_s: 6000           # 100 min: ~23,400 dimples
plan:
  communication: full
  fourier_terms: 24
  timestep_s: 0.2
  horizon_s: 2.0
  execute_s: 1.0
  seed: 1
acceptance:
  max_ergodic_metric: 0.01   # a smooth target on a small area: expected to be matched closely
  min_safe_margin_mm: 0.0
