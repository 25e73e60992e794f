"""The paper's tables (2, 3, 4) and figures (Fig. 4, Fig. 7 ablation, the 2D figure scenes)."""
