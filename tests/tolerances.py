"""Named tolerances, with units, used across the tests."""

#: Noise-free recovery: rotation error [rad].
NOISE_FREE_ROTATION_RAD = 1e-6
#: Noise-free recovery: translation error as a fraction of the scene size [-].
NOISE_FREE_TRANSLATION_REL = 1e-6
#: Analytic vs central-difference Jacobians (delta 1e-5 on O(1e3) m lever arms) [-], relative.
JACOBIAN_REL = 1e-6
#: Two factor implementations of the same range [m].
FACTOR_ERROR_M = 1e-9
#: Procrustes outputs: orthonormality and determinant [-].
ORTHONORMAL_ABS = 1e-12
#: Covariance identities, relative Frobenius error [-].
COVARIANCE_REL = 1e-6
#: Answers before and after moving the world frame by 5e6 m: rotation [rad].
OFFSET_ROTATION_RAD = 1e-8
#: ... or, for a weakly determined rotation, as a fraction of its own 1-sigma [-] (LM stops on the
#: cost's relative change, which fixes a weak rotation less tightly than a strong one).
OFFSET_ROTATION_SIGMA = 1e-6
#: ... and translation relative to the scene size [-].
OFFSET_TRANSLATION_REL = 1e-8
#: A compiled kernel against its numpy reference (the same arithmetic in another order) [-], relative.
KERNEL_REL = 1e-10
#: The compiled polish + gtsam's last step against gtsam LM from every basin: rotation and waypoints as
#: a fraction of their 1-sigma [-] (each LM stops on the cost's relative change, from another start).
POLISH_SIGMA = 1e-4
#: The compiled region walks against the numpy walks, each from its own Hessian: samples' statistics
#: and the fitted shapes [-], relative (round-off amplified by the walks' corrector steps).
WALKS_REL = 1e-7
#: The tracker's final result against the batch solve of the same data: rotation [rad], translation [m].
FINAL_ROTATION_RAD = 1e-9
FINAL_TRANSLATION_M = 1e-6
#: The tracker's estimate against the best cost over the data so far, in chi-square units (2 x cost difference).
TRACKER_CHI2_UNITS = 1.0
#: Share of seeded tracker steps that must be within TRACKER_CHI2_UNITS (the benchmark's target is 95 %).
TRACKER_MIN_SHARE = 0.9
#: The cheap step's numpy LM may end above gtsam's LM on the same batch factor by at most this, in chi-square units.
ENGINES_CHI2_UNITS = 1e-2
#: The interior-point method's compiled loop (initialization/sdp_kernel.py) against its numpy reference, the same
#: iterations: objective [-], relative (measured <= 6.4e-11 on the seeded problems, 1.7e-10 on degenerate costs).
IPM_KERNEL_OBJECTIVE_REL = 1e-9
#: ... and X [-], absolute, where X is well determined: round-off amplified by the degenerate optimal face (measured
#: <= 4.5e-8 on the seeded problems, median 1.3e-10; the numpy loop's own X moves by up to 1.1e-7 when P moves by 1e-16).
IPM_KERNEL_X_ABS = 1e-6
#: ``solve --truth`` on 40 seeded 60 dB problems (N = 30, sigma known): band of the median pose NEES (chi-square(6)
#: median 5.35; measured 5.96) and the least mean share of true waypoints inside the 95 % region (measured 0.91;
#: docs/uncertainty.md: 94.3 % over 300 problems, strongly correlated within a problem).
TRUTH_NEES_MEDIAN_BAND = (3.5, 8.5)
TRUTH_REGION_SHARE_MIN = 0.85
#: Noise-free (sigma 1e-4 m) truth comparison: waypoint and translation errors [m].
TRUTH_NOISELESS_M = 1e-2
#: scripts/region_reference.py on a 60 dB problem (the Gaussian exact): the in-set waypoints' bounding-box half-widths over
#: the Gaussian 95 % ellipsoid's [-]. Below 1: the box of finitely many samples falls short of the boundary (measured 0.75-0.87
#: with 150 live points); above 1 only by the ellipsoid's own linearisation.
REFERENCE_GAUSSIAN_BAND = (0.65, 1.05)
#: Two sampler seeds on that problem: the least share of one run's in-set waypoints inside the other's boxes, and the
#: largest median relative disagreement of the box half-widths [-].
REFERENCE_SEEDS_COVERED_MIN = 0.95
REFERENCE_SEEDS_MEDIAN_REL = 0.15
#: The mirror test: the least share of the in-set samples in each of the two parts (exactly symmetric: 1/2 ideally) [-].
REFERENCE_MIRROR_SHARE_MIN = 0.1
