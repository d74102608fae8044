"""Teacher-student distillation: the vision-based student of the paper.

* :mod:`.trajectories`: teacher-data files (ManiSkill's ``.h5`` + ``.json`` trajectory format plus the
  student's point clouds and pieces), atomic writes, validated reads.
* :mod:`.collect`: roll teachers out (or the scripted controller) and store chunks, resumable.
* :mod:`.encoder`: the PointNet encoder (128-D feature), its autoencoder and the Chamfer loss.
* :mod:`.pretrain`: autoencoder pre-training and :func:`~.pretrain.load_encoder` (frozen).
* :mod:`.networks`: student networks (MLP; per-group token transformer).
* :mod:`.dataset`: trajectory batches of 275-D student observations and teacher mean actions.
* :mod:`.bc`: behaviour cloning (MSE, AdamW), checkpoints, resume.
* :mod:`.dagger`: DAgger rounds (student-driven episodes labelled by the teacher), aggregation, resume.
* :mod:`.turn_router`: the quarter turn as a decision: a classifier on the first cloud routes between two students.
* :mod:`.policy`: a trained student (plain or routed) as an evaluation policy (``student:PATH``).

Submodules are imported on use (``from dexsingrasp_ms.distill import bc``), so importing the task
package stays light.
"""
