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
