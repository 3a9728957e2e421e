"""Reads a COLMAP text model with pycolmap, runs its bundle adjustment, prints the figures.

Called by tests/it/fuse.rs: `python tests/it/fuse_ba.py MODEL_DIR` prints one JSON object
(points, mean track length, mean reprojection error as written, after moving some cameras
off their poses and after the adjustment, whether the solver converged). A missing pycolmap is an ImportError and a non-zero exit: the test fails.
"""

import json
import sys

import pycolmap


def mean_error(rec: pycolmap.Reconstruction) -> float:
    """Recomputed from the poses and points (the stored errors are those of the file)."""
    rec.update_point_3d_errors()
    return rec.compute_mean_reprojection_error()


def main(model_dir: str) -> None:
    rec = pycolmap.Reconstruction(model_dir)
    before = mean_error(rec)
    points, mean_track = rec.num_points3D(), rec.compute_mean_track_length()
    # COLMAP's bundle adjustment takes points seen at least twice (its mapper makes no other).
    single = [i for i, p in rec.points3D.items() if p.track.length() < 2]
    for i in single:
        rec.delete_point3D(i)
    # Move the cameras after the first three off their poses: the adjustment has to bring them
    # back through the tracks (the first two fix the gauge, the third keeps the scale's
    # direction of motion).
    for image_id, image in rec.images.items():
        if image_id > 3:
            pose = image.frame.rig_from_world
            k = image_id - 3
            shifted = pycolmap.Rigid3d(
                pose.rotation, pose.translation + [0.04 * k, -0.025 * k, 0.015 * k]
            )
            image.frame.rig_from_world = shifted
    perturbed = mean_error(rec)
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.images:
        config.add_image(image_id)
    # Two cameras fix the gauge (position, orientation and scale).
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    options = pycolmap.BundleAdjustmentOptions()
    adjuster = pycolmap.create_default_bundle_adjuster(options, config, rec)
    summary = adjuster.solve()
    print(
        json.dumps(
            {
                "version": pycolmap.__version__,
                "images": rec.num_reg_images(),
                "points": points,
                "mean_track_length": mean_track,
                "points_adjusted": rec.num_points3D(),
                "observations_adjusted": rec.compute_num_observations(),
                "error_before": before,
                "error_perturbed": perturbed,
                "error_after": mean_error(rec),
                "termination": str(summary.termination_type),
                "usable": summary.is_solution_usable(),
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv[1])
