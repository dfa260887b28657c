from .knn import knn_points, KNN
from .sample_farthest_points import sample_farthest_points

__all__ = ["knn_points", "KNN", "sample_farthest_points"]
