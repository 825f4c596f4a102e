# Local + global tracking (posenet_hybrid.tracking.hybrid): the local hybrid tracker (lht) every
# frame, an IK-sampling recovery when the loss detector fires. These are the defaults.
hybrid:
  mode: local             # local: lht + recovery on a loss; global: few-particle IK sampling refined locally
  particles: 50           # the recovery's search: particles x annealing layers
  layers: 5
  refine: 4               # best particles refined by Levenberg-Marquardt (besides the search's estimate)
  lambda_joint: 0.5       # E_J = E_silh + lambda E_sens chooses the winner
  spread_m: 0.08          # recovery cloud: root translation std (m)
  spread_rad: 0.1         # ... root rotation std (rad)
  spread_joint_rad: 0.02  # ... joint angle std (rad; the IMUs keep the limbs)
  window: 20              # loss detector: frames of the running levels (medians)
  warmup: 3
  energy_ratio: 1.5       # loss: E_video > max(energy_floor, energy_ratio x level) ...
  energy_floor: 0.12
  energy_max: 0.2         # ... or > energy_max
  matched_drop: 0.06      # loss: matched contour fraction < level - matched_drop ...
  matched_min: 0.8        # ... or < matched_min
  sensor_ratio: 4.0       # loss: E_sens > max(sensor_floor, sensor_ratio x level)
  sensor_floor: 0.005
  max_root_speed: 4.0     # loss: root faster than this (m/s)
  fallback_rate: 0.5      # more losses than this in the last `window` frames: the full search (P) tracks alone
  seed: 0
# lht: and ikst: sections may set the trackers inside (configs/lht.yaml, configs/ikst.yaml fields)
