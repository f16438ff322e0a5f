"""A synthetic neutral face for the exprgen tests: the 20 named points (features.LANDMARKS) in the
face convention (cm; x the face's own left, y up, z forward), about ICT's proportions."""

FACE = {
    "brow_inner_left": (1.3, 4.9, 10.4), "brow_inner_right": (-1.2, 4.9, 10.5),
    "brow_outer_left": (5.5, 4.7, 8.6), "brow_outer_right": (-5.4, 4.7, 8.7),
    "eyelid_upper_left": (3.3, 4.0, 9.5), "eyelid_upper_right": (-3.2, 4.0, 9.5),
    "eyelid_lower_left": (3.2, 2.9, 9.4), "eyelid_lower_right": (-3.2, 3.0, 9.4),
    "eye_outer_left": (4.5, 3.5, 8.7), "eye_outer_right": (-4.5, 3.5, 8.7),
    "eye_inner_left": (1.8, 3.2, 9.3), "eye_inner_right": (-1.7, 3.2, 9.3),
    "nose_tip": (0.06, -0.2, 13.0), "nostril_left": (1.6, -1.0, 10.6), "nostril_right": (-1.5, -1.0, 10.7),
    "mouth_corner_left": (2.5, -3.5, 10.2), "mouth_corner_right": (-2.4, -3.5, 10.2),
    "lip_upper": (0.05, -3.25, 11.45), "lip_lower": (0.05, -3.45, 11.3), "chin": (0.06, -7.8, 10.1),
}
