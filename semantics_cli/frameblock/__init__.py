"""frameblock"""
