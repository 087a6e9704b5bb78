"""chip_vla.model"""
