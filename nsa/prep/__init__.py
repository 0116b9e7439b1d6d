"""Preprocessing: Umeyama alignment, identity normalisation, PCA."""
