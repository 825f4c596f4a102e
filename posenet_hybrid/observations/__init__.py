"""Image observations (thesis §2.4.1, ch. 4–5).

Submodules: :mod:`silhouettes` (background subtraction, silhouette contours
and their normals, foreground samples, exact Euclidean distance transforms).
"""
