"""chip_vla.runtime"""
