"""chip_vla.app"""
