"""Posebits pose estimation from one monocular image (thesis ch. 6).

Submodules: :mod:`definitions` (the three posebit kinds and the candidate pool,
§6.3.1), :mod:`hog` (spatial-pyramid HOG image features, §6.3.2, §6.7.1),
:mod:`ssvm` (structural SVM over those features, §6.3.2), :mod:`training`
(classifier training), :mod:`database` (MoCap database, posebyte classes,
§6.3.3, §6.5), :mod:`selection` (posebit selection by information gain,
§6.3.4), :mod:`proposals` (pose proposals, §6.3.3), :mod:`estimate` (3D pose
from 2D joints, §6.4), :mod:`retrieval` (image retrieval by posebytes, §6.8),
:mod:`imageset` and :mod:`render` (labelled image sets, §6.7.1), :mod:`joint_features`
(2D-joint features beside the HOG), :mod:`pipeline` (the default pipeline: one-bit classifiers,
soft prior, camera posebits, 2D-joint fit), :mod:`model` (the trained model bundle behind
``posenet-hybrid estimate`` / ``retrieve``), :mod:`fitting` (training it), :mod:`files`
(its image and joint files), :mod:`evaluation` and :mod:`eval_arms` (the §6.8 evaluation).
"""
