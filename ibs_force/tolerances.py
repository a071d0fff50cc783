"""Named tolerances, in one place.

Every figure is a fraction of the force's norm |F| (largest component error over |F|)
unless its name says otherwise.
"""

#: Method 1 and exact method 3 against the converged values: 40x better than
#: the 0.4 % by which the study's own methods disagree.
FORCE_REL_CONVERGED = 1e-4

#: Method 2 (spherical cap, exact for the sphere, no cut) against method 1 without cut on
#: the study's sphere mesh (itself converged to FORCE_REL_CONVERGED), over the 12 cases.
FORCE_REL_METHOD2 = 1e-4

#: Spread of the study's own methods in fz (physics notes §5: "up to 0.4 %").
STUDY_SPREAD_FZ = 4e-3

#: Force from a 1024 x 1024 rendered image against method 1.
FORCE_REL_IMAGE_1024 = 2e-4

#: Force from a distorted image through a calibrated camera file (the calibration's goal).
FORCE_REL_CALIBRATED = 3e-4

#: Relative accuracy to which the physics notes print its reference values (6 significant digits,
#: half a unit in the last place of the smallest component printed is below this).
REF_PRINT_REL = 5e-6

#: Floor of the norm in relative errors, as a fraction of the beam's total thrust: a target
#: the cut beam misses (sphere case 12) is compared in absolute terms (3e-8 N).
FORCE_FLOOR_REL_THRUST = 1e-6

#: Real-camera images (PSF <= 1 px, 0.5 % noise, bright glowing space): FORCE_REL_IMAGE_1024;
#: PSF 1.5 px, a 3 px motion smear, a 2 px defocus: this.
FORCE_REL_PSF15 = 5e-4

#: Edge-sensitive scenes (edges across the cut cone) through a real camera, PSF 0.6-1.2 px.
FORCE_REL_SCENE = 3e-4

#: An accuracy test must be able to fail: a 0.01 px dilation of its silhouette moves its
#: force by at least this share of |F|.
DILATION_MIN = 5e-5

#: The stated 1-sigma error is honest if the true error is within this factor of it in at
#: least 95 % of the images.
ERR_HONEST_FACTOR = 3.0
#: ... in at least this share of the images.
ERR_HONEST_SHARE = 0.95

#: A camera away from the apex (0.5 m beside it, or 0.6 m ahead on the axis), 1024 px:
#: with a noise-free depth image, and with 1 cm depth noise quantised to 1 mm.
FORCE_REL_OFFSET_DEPTH = 5e-4
FORCE_REL_OFFSET_DEPTH_NOISE = 1e-3
#: 1.5 m beside the apex, where the band of a cylinder's side beyond its front rim is wider
#: than the depth fits' window (cylinder case 15 with 1 cm noise): no goal in the study, the
#: outline reached all the same.
FORCE_REL_OFFSET_WIDE = 3e-3

#: A plate seen nearly edge-on by a camera 0.5 m beside the apex, its sliver a few pixels
#: wide (the worked tracking example's solar array at 45 m, 1024 px, a noise-free depth
#: image): the issue's goal for a camera away from the apex.
FORCE_REL_OFFSET_THIN = 1e-3

#: At the apex, a depth image or a range changes nothing: the same force to this share.
FORCE_REL_APEX_SAME = 1e-9
