"""Tag SLAM: globally consistent camera poses from AprilTags in raw fisheye images (GTSAM)."""
