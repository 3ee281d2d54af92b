"""Fitting materials and lights to images with optimistix (builds on jaxphong)."""
