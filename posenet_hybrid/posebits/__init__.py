"""Posebits pose estimation from one monocular image (thesis ch. 6).

Submodules: :mod:`hog` (spatial-pyramid HOG image features, §6.3.2 and §6.7.1),
:mod:`ssvm` (structural SVM over those features, §6.3.2).
"""
