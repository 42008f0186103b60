"""The paper's seed pipeline (Li et al. 2025), one stage per module. See docs/vision.md."""
