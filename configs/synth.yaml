# Defaults for `posenet-hybrid synth --config configs/synth.yaml --mocap FILE... --out DIR`
# (keys are the command's option names; the command line overrides them).
synth:
  suite: outdoor
  fps: 40.0
  seed: 0
  images: false
