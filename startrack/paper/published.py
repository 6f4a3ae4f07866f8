"""The paper's numbers and estimator configurations, as the reproduction targets use them.

Estimator dicts are :class:`~startrack.study.EstimatorSpec` entries (name,
settings, label) configured as in the paper's Sec. 5; the tables hold the
published values that the reports print beside ours.
"""

from __future__ import annotations

__all__ = [
    "COG", "COG_LUT", "COG_LIN", "THR3", "THR4", "IW_PIX", "IW_GAUSS", "IW_BROAD", "GR", "LSQ", "MLE", "ILSQF",
    "NP_SWEEP", "PAPER_TABLE2", "PAPER_CRLB", "TABLE2_TOL", "TABLE2_NAMES", "PAPER_TABLE1",
]

COG = {"name": "cog", "label": "cog"}
COG_LUT = {"name": "cog_lut", "label": "cog_lut"}
COG_LIN = {"name": "cog_linear", "label": "cog_linear"}
THR3 = {"name": "cog_threshold", "settings": {"n_sigma": 3.0}, "label": "thr3"}
THR4 = {"name": "cog_threshold", "settings": {"n_sigma": 4.0}, "label": "thr4"}
IW_PIX = {"name": "iwcog", "settings": {"weight": "pixel"}, "label": "iwcog_pix"}
IW_GAUSS = {"name": "iwcog", "settings": {"weight": "gauss"}, "label": "iwcog_gauss"}
IW_BROAD = {"name": "iwcog", "settings": {"weight": "pixel", "sigma_w": "=sqrt(2)*sigma_psf"}, "label": "iwcog_broad"}
GR = {"name": "gauss_regression", "label": "gauss_regression"}
LSQ = {"name": "lsq", "label": "lsq"}
MLE = {"name": "mle", "settings": {"background": 0.0}, "label": "mle"}
ILSQF = {"name": "ilsqf", "label": "ilsqf"}

#: photon numbers Np of the sweeps against Np (Figs. 3-5, 7), e-
NP_SWEEP = [500.0, 1000.0, 2000.0, 5000.0, 10000.0, 20000.0, 50000.0]

#: Table 2 of the paper: (Np, roi) -> label -> (sigma_n, sigma_psf)
PAPER_TABLE2 = {
    (1000, 3): {"cog": (0.074, 0.48), "cog_lut": (0.066, 0.60), "iwcog_pix": (0.081, 0.69), "thr3": (0.072, 0.53)},
    (1000, 5): {"cog": (0.091, 0.97), "cog_lut": (0.092, 1.01), "iwcog_pix": (0.064, 0.75), "thr3": (0.076, 0.53)},
    (1000, 7): {"cog": (0.120, 1.37), "cog_lut": (0.126, 1.37), "iwcog_pix": (0.064, 0.78), "thr3": (0.081, 0.51)},
    (10000, 3): {"cog": (0.028, 0.44), "cog_lut": (0.013, 0.55), "iwcog_pix": (0.049, 0.71), "thr3": (0.026, 0.44)},
    (10000, 5): {"cog": (0.015, 0.71), "cog_lut": (0.014, 0.93), "iwcog_pix": (0.015, 0.88), "thr3": (0.015, 0.58)},
    (10000, 7): {"cog": (0.017, 1.08), "cog_lut": (0.016, 1.40), "iwcog_pix": (0.015, 0.98), "thr3": (0.015, 0.58)},
}
#: the paper's CRLB minimum per Np: (sigma_n, sigma_psf)
PAPER_CRLB = {1000: (0.055, 0.49), 10000: (0.013, 0.69)}
#: largest |ours - paper| of sigma_n,x accepted by the Table 2 checks, per estimator
TABLE2_TOL = {"cog": 0.002, "cog_lut": 0.002, "iwcog_pix": 0.004, "thr3": 0.004}
#: the paper's column names of Table 2
TABLE2_NAMES = {"cog": "CoG", "cog_lut": "CoG Corr.", "iwcog_pix": "IWCoG", "thr3": "Thr. CoG", "mle": "mle",
                "lsq": "lsq"}

#: Table 1 of the paper (Matlab, 7x7): label -> relative execution time
PAPER_TABLE1 = [("cog", "CoG", 1.0), ("cog_linear", "linear correction", 1.0), ("cog_lut", "full correction", 3.4),
                ("iwcog_pix", "IWCoG", 13.7), ("thr3", "thresholded CoG", 2.5),
                ("gauss_regression", "2-D Gaussian regression", 16.8), ("ilsqf", "ILSQF", 2595.0)]
