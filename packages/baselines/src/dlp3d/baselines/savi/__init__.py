"""savi"""
