"""The paper's published numbers, for tables that put ours beside them (digest, Tables 3-4)."""

from __future__ import annotations

TABLE3_MEAN_MM = {
    "125-200-90": 0.427,
    "125-350-90": 0.401,
    "125-500-90": 0.348,
    "275-425-90": 0.462,
    "425-650-90": 0.518,
    "100-100-135": 0.962,
    "150-150-135": 0.520,
    "200-200-135": 0.410,
    "250-300-135": 0.406,
    "350-450-135": 0.431,
}
"""Table 3, real experiment, 30 configurations: mean position error per rod l1-l2-gamma, mm."""
TABLE3_OI = {
    "125-200-90": 1.432,
    "125-350-90": 1.604,
    "125-500-90": 1.716,
    "275-425-90": 1.828,
    "425-650-90": 1.937,
    "100-100-135": 0.975,
    "150-150-135": 1.341,
    "200-200-135": 1.473,
    "250-300-135": 1.595,
    "350-450-135": 1.654,
}
TABLE4_MEAN_MM = {
    ("3dm", 20): 0.345,
    ("3dm", 30): 0.323,
    ("3dm", 40): 0.302,
    ("6dm", 20): 0.841,
    ("6dm", 30): 0.714,
    ("6dm", 40): 0.616,
    ("multical", 20): 0.392,
    ("multical", 30): 0.348,
    ("multical", 40): 0.339,
}
"""Table 4, real experiment (3DM: laser scanner; 6DM: binocular vision), mean error, mm."""
FIG_S3_CLAIMS = (
    "MultiCal 10-20 % less accurate than 3DM/6DM at equal noise; "
    "1DM and CPA 60-70 % less accurate than MultiCal"
)
UNCALIBRATED_MEAN_MM = 2.211
UNCALIBRATED_MAX_MM = 6.245
