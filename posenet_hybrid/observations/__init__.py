"""Image observations (thesis §2.4.1, ch. 4–5).

Submodules: :mod:`silhouettes` (background subtraction, exact Euclidean distance transforms)
and :mod:`mask_points` (silhouette contours and their normals, foreground samples; re-exported
by :mod:`silhouettes`).
"""
