# Global trackers of thesis ch. 5, one annealer (posenet_hybrid.tracking.sampling.IKSTConfig).
# `posenet-hybrid track --tracker NAME` sets `method`: ikst (P), video-global (G),
# global-sensor-cost (GS) or rejection (RS).
ikst:
  method: ikst
  n_particles: 200        # thesis: 200 particles x 15 layers
  n_layers: 15
  noise: vmf              # vmf (MFN), gaussian (GN) or none (NN): the sensor-noise ablation
  kappa: 1000.0           # vMF concentration of the sensor noise (Eq. 5.34)
  alpha: 0.1              # diffusion scale alpha_Sigma (Eq. 5.37)
  survival: 0.5           # adaptive annealing schedule: effective sample size / N
  resampling: interacting # Gall's interacting selection, or multinomial
  schedule: adaptive
  spread: 0.02            # initial particle spread around the first pose (rad / m)
  prediction_noise: 0.3   # scale of the AR(3) prediction std when moving particles to the next frame
  diffusion_floor: null   # least diffusion std per frame [root m, root rad, joints rad]; null: the method's (video-global 0.02, 0.02, 0.03; the others 0.0003)
  samples: 500            # surface samples per camera of the silhouette cost
  cost_backend: auto      # silhouette cost: auto (compiled C++ op where it builds, else eager), eager, compiled
  appearance_weight: 0.3  # lambda2/lambda1 of Eq. 5.36: E_im = E_silh + w E_app (0: colour images unread; best measured, RESULTS.md)
  appearance_samples: 300 # surface samples of the appearance term
  appearance_sigma: 0.05  # colour noise of the part colour models (chromaticity units)
  appearance_chromaticity: true  # compare rgb/(r+g+b): invariant to the outdoor illumination gain
  sensor_weight: 0.5      # GS: mu2 of E = (1 - mu2) E_im + mu2 E2_sens
  sensor_knee_deg: 10.0   # GS: penalty slope 1 up to here, sensor_slope above
  sensor_slope: 5.0
  rejection_tol_deg: 10.0 # RS: accept a particle when every tracking sensor is within this
  rejection_budget_s: 2.0 # RS: time budget per frame for the rejection sampling
  seed: 0
