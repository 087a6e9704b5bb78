"""chip_vla.runtime.control"""
