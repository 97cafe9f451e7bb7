"""slate"""
