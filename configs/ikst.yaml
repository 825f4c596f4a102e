# Inverse-kinematics sampling tracker (thesis ch. 5). `video-global` is the same annealer over all
# 31 parameters without sensors.
ikst:
  n_particles: 200        # thesis: 200 particles x 15 layers
  n_layers: 15
  noise: vmf              # vmf (MFN), gaussian (GN) or none (NN): the sensor-noise ablation
  kappa: 1000.0           # vMF concentration of the sensor noise (Eq. 5.34)
  alpha: 0.4              # diffusion scale alpha_Sigma (Eq. 5.37)
  survival: 0.5           # adaptive annealing schedule: effective sample size / N
  resampling: interacting # Gall's interacting selection, or multinomial
  schedule: adaptive
  spread: 0.02
  prediction_noise: 1.0
  samples: 500            # surface samples per camera of the silhouette cost
  seed: 0
