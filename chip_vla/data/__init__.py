"""chip_vla.data"""
