"""Kernels shipped with vk (kernel.json + weights.safetensors per folder)."""
