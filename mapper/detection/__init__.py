"""From images to marker corners: reading videos, image folders and cameras (``video``), ArUco detection over
a whole input (``detect``) and the edge-fit corner refinement (``corners``, compiled in ``edgefit_kernel``)."""
