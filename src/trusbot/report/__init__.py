"""Reports: figures and the HTML page of the demo."""
