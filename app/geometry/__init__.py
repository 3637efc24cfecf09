"""Geometric change detection (issue 4): open3d is imported only in this package."""
