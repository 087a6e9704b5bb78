"""chip_vla.runtime.robot"""
