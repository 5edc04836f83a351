add_subdirectory(estimator)
add_subdirectory(store)
add_subdirectory(service)
add_subdirectory(sim)
