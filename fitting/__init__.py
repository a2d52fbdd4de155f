"""fitting: inverse fitting of diffgz scenes (materials, lights) and its reports.

Empty for now; the material-fitting issue fills it. Nothing in diffgz imports it.
"""
