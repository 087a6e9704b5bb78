"""chip_vla.runtime.serving"""
