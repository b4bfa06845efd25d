"""Celery workers that run the planner on stored plans. Never imports api/."""
