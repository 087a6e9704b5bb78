"""chip_vla.train"""
